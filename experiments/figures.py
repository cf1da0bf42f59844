"""One definition per experiment (the paper's Figs. 3–6 and 8–12, beside a sensitivity panel):
task, methods (Config overrides), panels, budget, seeds.

Budgets and seed counts are sized for a 2-core machine (the paper averages 20 seeds at larger
budgets); ``python -m experiments run FIG --seeds N --budget STEPS`` overrides both.
Methods are named as in the paper's panels; a method is a dict of ``Config`` fields over the
paper's configuration (``--preset paper``; the runner passes it unless the method names another
preset). "PTF-A3C" is the paper's; "PTF-A3C default" is what ``launch.py`` runs with no flags.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

from a3c_ptf.presets import PINBALL_PTF_A3C

#: Default env-step budgets per domain (overridable with --budget).
BUDGET = {"grid": 300_000, "pinball": 1_000_000, "reacher": 2_000_000}
#: Default seeds per domain (the paper used 20).
SEEDS = {"grid": 10, "pinball": 10, "reacher": 10}
#: Optimal average discounted return of the grid targets (γ = 0.99, uniform start; computed for
#: g′ = (15, 9) on W and on W′): the curves' ceiling.
GRID_OPTIMUM = {"W": 4.25, "W_prime": 4.26}

A3C = {"algo": "a3c"}
PTF_A3C = {"algo": "ptf-a3c"}
PPO = {"algo": "ppo"}
PTF_PPO = {"algo": "ptf-ppo"}
CAPS = {"algo": "caps"}

IMPERFECT_GRID = [f"sources/imperfect/grid-G{i}.pt" for i in range(1, 5)]

PAIRS_A3C = ("A3C vs PTF-A3C", ("A3C", "PTF-A3C"))
PAIRS_PPO = ("PPO vs PTF-PPO", ("PPO", "PTF-PPO"))
PAIRS_CAPS = ("Deep-CAPS vs PTF-A3C", ("Deep-CAPS", "PTF-A3C"))


@dataclass(frozen=True)
class Figure:
    """One experiment: every (method, seed) is one run of ``launch.py`` on ``task``."""

    name: str
    paper: str  # which figure of the paper (or "extra")
    title: str
    task: str
    methods: dict[str, dict]
    panels: tuple[tuple[str, tuple[str, ...]], ...]
    budget: int
    seeds: int
    workers: int = 1  # actor workers per run (a method may override with "workers")
    optimum: float | None = None  # drawn dashed; the 90 % threshold is taken of it
    metric: str = "discounted_return"  # the progress.csv column that is plotted
    claims: tuple[str, ...] = ()  # the paper's claims this figure checks
    notes: str = ""

    @property
    def other_scale(self) -> tuple[str, ...]:
        """The methods trained on another reward than the figure's (``reward``, or a preset
        that sets one): their returns are in other units, so they set no threshold. A success
        rate is comparable across rewards: then none is."""
        if self.metric not in ("discounted_return", "episodic_return"):
            return ()
        from a3c_ptf.presets import preset_values
        return tuple(m for m, o in self.methods.items()
                     if o.get("reward") or preset_values(o.get("preset", "paper"),
                                                         self.domain, o["algo"]).get("reward"))

    def __post_init__(self):
        for title, members in self.panels:
            missing = [m for m in members if m not in self.methods]
            if missing:
                raise ValueError(f"{self.name}: panel {title!r} names unknown methods {missing}")

    @property
    def domain(self) -> str:
        return self.task.split("-")[0]


def slug(name: str) -> str:
    """A method's folder name: ASCII, lower case, '-' separated ("PTF-A3C λ=0.01" → ...)."""
    text = name.replace("λ", "lambda").replace("ξ", "xi").replace("×", "x").lower()
    return re.sub(r"[^a-z0-9.]+", "-", text).strip("-")


def sources_with_primitives(domain: str) -> list[str]:
    """The domain's shipped sources, then its primitive policies (``sources/primitives.py``)."""
    from a3c_ptf.sources import PRIMITIVE_NAMES
    from envs.tasks import SOURCE_TASKS
    return ([f"sources/{t}.pt" for t in SOURCE_TASKS[domain]]
            + [f"sources/primitive/{domain}-{n}.pt" for n in PRIMITIVE_NAMES[domain]])


def default_method(domain: str) -> dict:
    """PTF-A3C as ``launch.py`` runs it with no flags (``--preset default``, a3c_ptf/presets.py),
    spelled as the runs that measured it spelled it, so that the runner shares them: π as an
    option on the grid, on pinball the relative scale with the primitive options, round 10's
    H21 and round 17's learning rate 2e-3 annealed to 0 (the runs of ``h17-*`` "lr 2e-3
    anneal"), the authors' preset on reacher.
    ``tests/test_experiments.py`` holds each to what launch.py resolves (and fig8's "PTF-PPO
    default", pinball's PTF-PPO)."""
    if domain == "reacher":
        return {**PTF_A3C, "preset": "authors"}
    if domain == "pinball":
        return {**PINBALL_RELATIVE, **PINBALL_PTF_A3C}
    return {**PTF_A3C, "self_option": True}


DEFAULT = "PTF-A3C default"
#: The relative scale with the primitive options: pinball's PTF-PPO default, and its PTF-A3C
#: default until round 10 (docs/TRANSFER.md, findings 38, 53, 54).
FORMER_DEFAULT = "PTF-A3C relative with primitives"
DEFAULT_PANEL = ("A3C vs this project's default PTF-A3C", ("A3C", DEFAULT))
DEFAULT_CLAIMS = ("(this project's default) PTF-A3C's AUC and final return are at or above A3C's",)


PINBALL_RELATIVE = {**PTF_A3C, "transfer_scale": "relative",
                    "sources": sources_with_primitives("pinball")}
#: Pinball's default PTF-A3C of rounds 10 to 17 (docs/TRANSFER.md, finding 62): the relative
#: scale with the primitive options, one Eq. (5) step per 512 transitions, f on the budget clock,
#: λ = 0.3, the paper's constant learning rate. Spelled out, not taken from the presets, so that
#: the rounds and the long view that measured it keep their runs when the default moves on.
ROUND10_ADDS = {"termination_batch": 512, "transfer_clock": "budget", "imitation_coef": 0.3}
ROUND10_DEFAULT = {**PINBALL_RELATIVE, **ROUND10_ADDS}
#: Its label where a figure shows it beside the default that replaced it (round 17: the learning
#: rate 2e-3 annealed to 0).
PINBALL_R10 = "PTF-A3C default of rounds 10–17"
#: What "PTF-A3C default" means in the figures that measured the default of rounds 10–17.
R10_NOTE = ("\"PTF-A3C default\" here is the default of rounds 10–17, at the paper's constant "
            "learning rate 3e-4; the default since round 17 anneals 2e-3 to 0 (docs/TRANSFER.md, "
            "finding 73).")
R10_PANEL = ("A3C vs the default, and the default of rounds 10–17 (the paper's constant lr 3e-4)",
             ("A3C", PINBALL_R10, DEFAULT))


def _three_pairs(name, paper, title, task, domain, optimum=None, claims_extra=(), notes="",
                 extra_methods=None, extra_panels=(), claims_last=()):
    return Figure(
        name=name, paper=paper, title=title, task=task,
        methods={"A3C": A3C, "PTF-A3C": PTF_A3C, "PPO": PPO, "PTF-PPO": PTF_PPO,
                 "Deep-CAPS": CAPS, DEFAULT: default_method(domain), **(extra_methods or {})},
        panels=(PAIRS_A3C, PAIRS_PPO, PAIRS_CAPS, DEFAULT_PANEL) + tuple(extra_panels),
        budget=BUDGET[domain], seeds=SEEDS[domain], optimum=optimum,
        claims=("PTF-A3C learns faster than A3C",
                "PTF-PPO learns faster than PPO",
                "PTF-A3C learns faster than Deep-CAPS and ends above it") + tuple(claims_extra)
        + DEFAULT_CLAIMS + tuple(claims_last),
        notes=notes)


#: Issue 14's preset panels on the pinball and reacher figures: A3C and PTF-A3C under the
#: authors' configuration (``--preset authors``: their reward, λ, networks, f, ξ, per-transition
#: terminations; docs/PRESETS.md), 3 seeds, at the figure's budget. The paper's preset is the
#: default (``tests/test_presets.py`` holds the two equal), so its panel is the first one.
AUTHORS_PRESET = {"A3C authors preset": {**A3C, "preset": "authors"},
                  "PTF-A3C authors preset": {**PTF_A3C, "preset": "authors"}}
AUTHORS_PANEL = ("the authors' preset: A3C vs PTF-A3C, 3 seeds (their own reward)",
                 tuple(AUTHORS_PRESET))
AUTHORS_CLAIM = "(the authors' preset) PTF-A3C ends at or above A3C run with the same preset"


#: Pinball's paper reward is normalised by 10,000, so its policy loss is ~1e-3 while the Gaussian
#: transfer loss is ~1: with λ = 1 the imitation swamps the return, and with 500-step episodes
#: f(t), counted in episodes, hardly decays within the budget. Two extra variants show each
#: cause: the authors' λ = 0.01, and t counted in updates (f halves after ≈ 96k steps).
PINBALL_CLAIMS = ("(not the paper's) With the authors' λ = 0.01 PTF-A3C learns faster than A3C",
                  "(not the paper's) With t counted in updates PTF-A3C learns faster than A3C")
PINBALL_PPO_CLAIMS = ("(this project's default) PTF-PPO's AUC and final return are at or above "
                      "PPO's",)
PINBALL_EXTRAS = dict(
    extra_methods={"PTF-A3C λ=0.01": {**PTF_A3C, "imitation_coef": 0.01},
                   "PTF-A3C t in updates": {**PTF_A3C, "transfer_clock": "updates"},
                   **AUTHORS_PRESET,
                   # PTF-A3C's pinball default on PTF-PPO (docs/TRANSFER.md, finding 54).
                   "PTF-PPO default": {**PINBALL_RELATIVE, **PTF_PPO},
                   PINBALL_R10: ROUND10_DEFAULT},
    extra_panels=(("A3C vs PTF-A3C with the authors' λ = 0.01, or t in updates",
                   ("A3C", "PTF-A3C", "PTF-A3C λ=0.01", "PTF-A3C t in updates")),
                  AUTHORS_PANEL,
                  ("PPO vs this project's default PTF-PPO (on pinball: the relative scale, the "
                   "primitive options)", ("PPO", "PTF-PPO", "PTF-PPO default")),
                  R10_PANEL),
    notes="Extra panel: PTF-A3C with the authors' λ = 0.01, and with t counted in updates "
          "(the paper's λ = 1 and t in episodes elsewhere).")


def _sensitivity() -> Figure:
    variants = {
        "PTF-A3C λ=0.01": {"imitation_coef": 0.01},
        "PTF-A3C ξ adaptive": {"xi": "adaptive"},
        "PTF-A3C double max": {"double_max": True},
        "PTF-A3C t in updates": {"transfer_clock": "updates"},
    }
    methods = {"PTF-A3C": PTF_A3C, **{k: {**PTF_A3C, **v} for k, v in variants.items()}}
    what = {"PTF-A3C λ=0.01": "λ = 1 (paper) vs 0.01 (authors' code)",
            "PTF-A3C ξ adaptive": "ξ = 0.001 (paper) vs adaptive gap (authors' code)",
            "PTF-A3C double max": "plain (paper) vs double-DQN max in U (authors' code)",
            "PTF-A3C t in updates": "t counted in episodes (default) vs updates"}
    return Figure(
        name="sensitivity", paper="extra", task="grid-gprime",
        title="Sensitivity of PTF-A3C on g′ (W) to the choices where the paper and the "
              "authors' code part ways",
        methods=methods, panels=tuple((what[k], ("PTF-A3C", k)) for k in variants),
        budget=BUDGET["grid"], seeds=SEEDS["grid"], optimum=GRID_OPTIMUM["W"],
        claims=tuple(f"{what[k]}: does the choice move the result?" for k in variants))


#: The hypotheses for a PTF default that transfers in every domain (docs/TRANSFER.md): each adds
#: one scale-free change to the one before it.
HYPOTHESES = {
    "PTF-A3C relative": {"transfer_scale": "relative"},
    "PTF-A3C relative ξ adaptive": {"transfer_scale": "relative", "xi": "adaptive"},
    "PTF-A3C relative ξ adaptive budget clock": {"transfer_scale": "relative", "xi": "adaptive",
                                                 "transfer_clock": "budget"},
    "PTF-A3C relative ξ adaptive budget clock β per transition": {
        "transfer_scale": "relative", "xi": "adaptive", "transfer_clock": "budget",
        "termination_updates": "transition"},
    "PTF-A3C relative λ=0.1 ξ adaptive budget clock": {
        "transfer_scale": "relative", "imitation_coef": 0.1, "xi": "adaptive",
        "transfer_clock": "budget"},
    # f halves at a quarter of the budget instead of half of it.
    "PTF-A3C relative ξ adaptive quarter clock": {
        "transfer_scale": "relative", "xi": "adaptive", "transfer_clock": "budget",
        "f_decay": 0.002},
    "PTF-A3C relative λ=0.1 ξ adaptive quarter clock": {
        "transfer_scale": "relative", "imitation_coef": 0.1, "xi": "adaptive",
        "transfer_clock": "budget", "f_decay": 0.002},
    # Imitation first (10× the policy gradient: π follows the active source, so the option
    # values can tell the sources apart), then the policy gradient alone once f has decayed.
    "PTF-A3C relative λ=10 ξ adaptive quarter clock": {
        "transfer_scale": "relative", "imitation_coef": 10.0, "xi": "adaptive",
        "transfer_clock": "budget", "f_decay": 0.002},
    "PTF-A3C authors preset": {"preset": "authors"},
    # ξ in units of the option values: β then follows the real option-value gaps.
    "PTF-A3C relative ξ relative budget clock": {
        "transfer_scale": "relative", "xi": "relative", "transfer_clock": "budget"},
    # ... and ε on the budget clock too: the options are greedy by 16 % of the budget, while f
    # is still high, so the imitation phase follows the best source, not a random one.
    "PTF-A3C relative λ=10 ξ relative quarter clock ε budget": {
        "transfer_scale": "relative", "imitation_coef": 10.0, "xi": "relative",
        "transfer_clock": "budget", "f_decay": 0.002, "epsilon_clock": "budget"},
    # Round 2, with sources whose σ is not degenerate (docs/SOURCES.md): the option values now
    # single out the useful source, but only once ε is low; ε on the budget clock makes the
    # options greedy while f is still high, so the imitation follows the source they chose.
    "PTF-A3C relative ξ adaptive quarter clock ε budget": {
        "transfer_scale": "relative", "xi": "adaptive", "transfer_clock": "budget",
        "f_decay": 0.002, "epsilon_clock": "budget"},
    "PTF-A3C relative λ=0.3 ξ adaptive quarter clock ε budget": {
        "transfer_scale": "relative", "imitation_coef": 0.3, "xi": "adaptive",
        "transfer_clock": "budget", "f_decay": 0.002, "epsilon_clock": "budget"},
    "PTF-A3C relative λ=0.1 ξ adaptive quarter clock ε budget": {
        "transfer_scale": "relative", "imitation_coef": 0.1, "xi": "adaptive",
        "transfer_clock": "budget", "f_decay": 0.002, "epsilon_clock": "budget"},
    # ... with f halving at half the budget: the early lead (success 0.54 at 134k steps on
    # pinball-g; A3C 0.41 at 106k) was lost once f had decayed by a quarter of the budget.
    "PTF-A3C relative ξ adaptive budget clock ε budget": {
        "transfer_scale": "relative", "xi": "adaptive", "transfer_clock": "budget",
        "epsilon_clock": "budget"},
    # Round 3: imitating a wide source (pinball-G2's median σ is 0.87 on actions in [-1, 1])
    # pulled π's entropy to 3.0, a near-random policy that the policy gradient then had to
    # narrow again; here L_H moves π's mean only.
    "PTF-A3C relative λ=0.3 ξ adaptive quarter clock ε budget mean only": {
        "transfer_scale": "relative", "imitation_coef": 0.3, "xi": "adaptive",
        "transfer_clock": "budget", "f_decay": 0.002, "epsilon_clock": "budget",
        "imitate_mean_only": True},
    # f halving at an eighth of the budget, ε greedy by 8 % of it (on the budget clock): the
    # imitation's early lead (G1 alone: success 0.43 over the first 50k steps against A3C's
    # 0.13–0.24) kept short, so the policy gradient has the rest of the budget.
    "PTF-A3C relative ξ adaptive eighth clock fast ε": {
        "transfer_scale": "relative", "xi": "adaptive", "transfer_clock": "budget",
        "f_decay": 0.004, "epsilon_clock": "budget", "epsilon_decay": 0.002},
    "PTF-A3C relative ξ adaptive eighth clock fast ε mean only": {
        "transfer_scale": "relative", "xi": "adaptive", "transfer_clock": "budget",
        "f_decay": 0.004, "epsilon_clock": "budget", "epsilon_decay": 0.002,
        "imitate_mean_only": True},
    # The sources' tanh means sit at ±0.98–1 on many states (pinball-G1: 41 % of its first
    # dimension past tanh 2.5); imitating them saturated π's mean (up to 60 % of the dimensions
    # once f had decayed, A3C: 0–1 %), where the policy gradient barely moves it.
    "PTF-A3C relative ξ adaptive eighth clock fast ε mean ≤ 0.9": {
        "transfer_scale": "relative", "xi": "adaptive", "transfer_clock": "budget",
        "f_decay": 0.004, "epsilon_clock": "budget", "epsilon_decay": 0.002,
        "source_mean_limit": 0.9},
    "PTF-A3C relative ξ adaptive quarter clock ε budget mean ≤ 0.9": {
        "transfer_scale": "relative", "xi": "adaptive", "transfer_clock": "budget",
        "f_decay": 0.002, "epsilon_clock": "budget", "source_mean_limit": 0.9},
    # Imitate a source only where its option value beats π's own value (--transfer-gate value):
    # on pinball-g the one useful source solves g 37 % of the time, A3C reaches 70 %, and
    # imitating it past that point kept π at the source's level (docs/TRANSFER.md, finding 13).
    "PTF-A3C relative value gate": {"transfer_scale": "relative", "transfer_gate": "value"},
    # ... on the paper's absolute scale: g's long, strong imitation where a source is worth
    # more than π (early on, everywhere), none where it is not (W′'s walls moved).
    "PTF-A3C value gate": {"transfer_gate": "value"},
    # Round 4 on the grid: the relative scale wins g′ (0.74× A3C's steps) and W′ but loses g
    # (0.82× against the paper's 0.50×), where the long imitation at hundreds of times the
    # policy gradient is what pays; here imitation may reach ten times the policy gradient.
    "PTF-A3C relative λ=10": {"transfer_scale": "relative", "imitation_coef": 10.0},
    # On pinball the gate was open on every step (finding 27): with the paper's step cost π's
    # V(s) is below every option value. On the authors' reward (+10 at the goal, 0 per step)
    # V(s) starts at 0 and rises where π reaches the goal.
    "PTF-A3C value gate sparse reward": {"transfer_gate": "value", "reward": "sparse"},
    "PTF-A3C relative ξ adaptive budget clock value gate": {
        "transfer_scale": "relative", "xi": "adaptive", "transfer_clock": "budget",
        "transfer_gate": "value"},
    # Round 4, reacher with the retrained sources: reacher-R2's mean sits at ±1 with σ up to 13.5
    # (bang-bang) and reacher-R3's σ falls to 1e-5 (docs/SOURCES.md). Imitating π's mean only
    # keeps a wide source from widening π, and the σ floor keeps a narrow one from blowing up
    # the cross-entropy's 1/σ² gradient.
    "PTF-A3C relative λ=0.1 ξ adaptive budget clock mean only σ ≥ 0.1": {
        "transfer_scale": "relative", "imitation_coef": 0.1, "xi": "adaptive",
        "transfer_clock": "budget", "imitate_mean_only": True, "source_std_floor": 0.1},
    # ... the first round-4 runs imitated π up to σ ≈ 300–750 and a saturated mean: a σ
    # ceiling (cross-entropy and applicability mask) and the mean limit take both away, and a
    # bang-bang source is then applicable only near its ±1.
    "PTF-A3C σ ≤ 0.5": {"source_std_ceiling": 0.5},
    "PTF-A3C relative λ=0.1 ξ adaptive budget clock σ ≤ 0.5": {
        "transfer_scale": "relative", "imitation_coef": 0.1, "xi": "adaptive",
        "transfer_clock": "budget", "source_std_ceiling": 0.5},
    "PTF-A3C relative λ=0.1 ξ adaptive budget clock σ ≤ 0.5 mean ≤ 0.9": {
        "transfer_scale": "relative", "imitation_coef": 0.1, "xi": "adaptive",
        "transfer_clock": "budget", "source_std_ceiling": 0.5, "source_mean_limit": 0.9},
    # A control: the PTF worker with f ≡ 0 (no imitation) must learn as A3C does.
    "PTF-A3C no transfer": {"transfer_weight": "none"},
    "PTF-A3C relative ξ adaptive quarter clock ε budget mean only": {
        "transfer_scale": "relative", "xi": "adaptive", "transfer_clock": "budget",
        "f_decay": 0.002, "epsilon_clock": "budget", "imitate_mean_only": True},
    # Round 5, reacher: once imitation has faded π's σ still grows to 300–750 with its mean
    # saturated (finding 24). With log π of the sampled action, a sample far past ±1 is clipped
    # to ±1 anyway, so a wider σ costs nothing where ±1 pays; log π of the clipped action (the
    # authors' reacher and pinball code) takes that incentive away.
    "PTF-A3C clipped log π": {"log_prob_of": "clipped"},
    "PTF-A3C relative λ=0.1 ξ adaptive budget clock clipped log π": {
        "transfer_scale": "relative", "imitation_coef": 0.1, "xi": "adaptive",
        "transfer_clock": "budget", "log_prob_of": "clipped"},
    # ... but with the clipped action σ still grew to 240–580 (seed 1): once nearly every
    # sample is clipped, the policy gradient barely reaches σ. A smooth bound on π's σ
    # (--std-max 1, the half-width of the action box) keeps σ where it still acts on it.
    "PTF-A3C std max 1": {"std_max": 1.0},
    "PTF-A3C relative λ=0.1 ξ adaptive budget clock std max 1": {
        "transfer_scale": "relative", "imitation_coef": 0.1, "xi": "adaptive",
        "transfer_clock": "budget", "std_max": 1.0},
}


#: Rounds 10 to 12 of docs/TRANSFER.md (H20–H26), run at the figures' 1M steps.
ROUND10 = ("PTF-A3C relative with primitives β batch 512 budget clock",
           "PTF-A3C relative λ=0.3 with primitives β batch 512 budget clock",
           "PTF-A3C relative λ=0.1 with primitives β batch 512 budget clock")
ROUND11 = ("PTF-A3C relative λ=0.3 with primitives β batch 512 quarter clock",
           "PTF-A3C relative λ=0.3 with primitives β batch 512 eighth clock")
ROUND12 = ("PTF-A3C relative λ=0.3 with primitives β batch 512 budget clock mean only",
           "PTF-A3C relative λ=1 with primitives β batch 512 budget clock mean only")


#: Round 13 of docs/TRANSFER.md: A3C's fall on the long view (finding 65), where π's σ is at its
#: lowest and the actor's gradient norm runs to 10–1,000× its usual 0.1–0.4 under the clip of 10.
FALL = {"A3C clip 1": {**A3C, "max_grad_norm": 1.0},
        "A3C entropy 1e-3": {**A3C, "entropy_coef": 1e-3},
        "A3C σ ≥ 0.1": {**A3C, "std_min": 0.1}}


def _round13() -> Figure:
    """A3C on pinball-g′ to 5M env steps, as in fig9-long (whose A3C runs it shares), with a
    tighter gradient clip, a larger entropy bonus or a floor on π's σ: does any keep A3C from
    falling?"""
    return Figure(
        name="h13-pinball-gprime", paper="extra", task="pinball-gprime",
        title="Round 13 on pinball-g′ to 5M env steps: A3C's fall, with the gradient clipped "
              "at 1, an entropy bonus of 1e-3 or a floor of 0.1 on π's σ (docs/TRANSFER.md)",
        methods={"A3C": A3C, **FALL},
        panels=(("A3C (ρ = 1e-4, clip 10, σ ≥ 1e-5), clip 1, ρ = 1e-3, σ ≥ 0.1",
                 ("A3C", *FALL)),),
        budget=5_000_000, seeds=3,
        claims=("(round 13) With the gradient clipped at 1, A3C does not fall after 2M steps",
                "(round 13) With an entropy bonus of 1e-3, A3C does not fall after 2M steps",
                "(round 13) With π's σ at least 0.1, A3C does not fall after 2M steps"),
        notes="The A3C runs are fig9-long's. The clip bounds the actor's and the critic's "
              "gradient norms each (`--max-grad-norm`); ρ is `--entropy-coef`; the floor is "
              "`--std-min` (σ = softplus + 0.1).")


def _round14(name: str, task: str) -> Figure:
    """Round 13's larger entropy bonus at fig8/fig9's budget (1M env steps), on A3C and on the
    default: does it bring the climb sooner, and is that transfer or the bonus? A3C's and the
    default's own runs are fig8's/fig9's."""
    default = ROUND10_DEFAULT
    return Figure(
        name=name, paper="extra", task=task,
        title=f"Round 14 on {task}: A3C and the default PTF-A3C with an entropy bonus of 1e-3 "
              "(docs/TRANSFER.md)",
        methods={"A3C": A3C, "A3C entropy 1e-3": {**A3C, "entropy_coef": 1e-3},
                 DEFAULT: default, f"{DEFAULT} entropy 1e-3": {**default, "entropy_coef": 1e-3}},
        panels=(("A3C and the default, ρ = 1e-4 (the paper's) and 1e-3",
                 ("A3C", "A3C entropy 1e-3", DEFAULT, f"{DEFAULT} entropy 1e-3")),),
        budget=1_000_000, seeds=3,
        claims=("(round 14) With ρ = 1e-3 the default PTF-A3C reaches A3C's final return "
                "(ρ = 1e-4) in ≤ 0.6× A3C's env steps",
                "(round 14) With ρ = 1e-3 on both, the default PTF-A3C's AUC and final return are "
                "at or above A3C's"),
        notes=R10_NOTE)


def _round15(name: str, task: str) -> Figure:
    """The default PTF-A3C on pinball with π itself as one more option (the grid's default),
    at fig8's budget: where π's value beats every source's, nothing is imitated there. A3C's
    and the default's own runs are fig8's."""
    default = ROUND10_DEFAULT
    return Figure(
        name=name, paper="extra", task=task,
        title=f"Round 15 on {task}: the default PTF-A3C with π as an option "
              "(docs/TRANSFER.md)",
        methods={"A3C": A3C, DEFAULT: default,
                 f"{DEFAULT} self option": {**default, "self_option": True}},
        panels=(("A3C, the default, the default with π as an option",
                 ("A3C", DEFAULT, f"{DEFAULT} self option")),),
        budget=1_000_000, seeds=3,
        claims=("(round 15) With π as an option the default PTF-A3C reaches A3C's final "
                "return in ≤ 0.6× A3C's env steps",),
        notes=R10_NOTE)


def _round16(name: str, task: str) -> Figure:
    """The long view (fig8-long, whose runs it shares) with the learning rate annealed to 0 at
    the 5M-step budget, on the default PTF-A3C and on A3C: does it keep the default from
    falling after its lead? Resumed from before their falls, the default's runs held with it
    (docs/TRANSFER.md, round 16)."""
    default = ROUND10_DEFAULT
    anneal = {"lr_anneal": "linear"}
    return Figure(
        name=name, paper="extra", task=task,
        title=f"Round 16 on {task} to 5M env steps: A3C and the default PTF-A3C with the "
              "learning rate annealed to 0 (docs/TRANSFER.md)",
        methods={"A3C": A3C, DEFAULT: default, "A3C lr anneal": {**A3C, **anneal},
                 f"{DEFAULT} lr anneal": {**default, **anneal}},
        panels=(("A3C and the default, a constant learning rate (the paper's) and one annealed "
                 "to 0", ("A3C", DEFAULT, "A3C lr anneal", f"{DEFAULT} lr anneal")),),
        budget=5_000_000, seeds=3,
        claims=("(round 16) With the learning rate annealed, the default PTF-A3C does not fall "
                "after 2M steps, and its final return is at or above A3C's",),
        notes=f"{R10_NOTE} A3C's and the default's runs (a constant learning rate) are "
              "fig8-long's. "
              "`--lr-anneal linear`: lr·(1 − env steps / budget).")


def _annealed(method: dict, lr: float) -> dict:
    """``method`` with its learning rate ``lr`` annealed linearly to 0 (``--lr-anneal``)."""
    return {**method, "lr_anneal": "linear", "lr": lr}


def _round17(name: str, task: str) -> Figure:
    """The default PTF-A3C and A3C at fig8's budget with the learning rate annealed to 0
    (round 16's fix for the long view), at the paper's rate and at larger ones, as Mnih et al.
    (2016) ran A3C: does a larger annealed rate bring the climb sooner? A3C's and the default's
    own runs (a constant 3e-4) are fig8's on pinball-g and fig9's on pinball-g′."""
    default = ROUND10_DEFAULT
    shared_with = "fig8" if task == "pinball-g" else "fig9"
    methods = {"A3C": A3C, DEFAULT: default,
               f"{DEFAULT} lr anneal": _annealed(default, 3e-4),
               f"{DEFAULT} lr 6e-4 anneal": _annealed(default, 6e-4),
               f"{DEFAULT} lr 1e-3 anneal": _annealed(default, 1e-3),
               f"{DEFAULT} lr 2e-3 anneal": _annealed(default, 2e-3),
               f"{DEFAULT} lr 1e-3": {**default, "lr": 1e-3},
               "A3C lr 6e-4 anneal": _annealed(A3C, 6e-4),
               "A3C lr 1e-3 anneal": _annealed(A3C, 1e-3)}
    return Figure(
        name=name, paper="extra", task=task,
        title=f"Round 17 on {task}: A3C and the default PTF-A3C with the learning rate "
              "annealed to 0, at 3e-4 and larger (docs/TRANSFER.md)",
        methods=methods,
        panels=(("A3C and the default at 3e-4, constant and annealed",
                 ("A3C", DEFAULT, f"{DEFAULT} lr anneal")),
                ("larger annealed rates",
                 ("A3C", DEFAULT, f"{DEFAULT} lr 6e-4 anneal", f"{DEFAULT} lr 1e-3 anneal",
                  f"{DEFAULT} lr 2e-3 anneal")),
                ("A3C at the larger annealed rates; the default at 1e-3, constant and annealed",
                 ("A3C", "A3C lr 6e-4 anneal", "A3C lr 1e-3 anneal", f"{DEFAULT} lr 1e-3",
                  f"{DEFAULT} lr 1e-3 anneal"))),
        budget=1_000_000, seeds=3,
        claims=("(round 17) With a larger learning rate annealed to 0 the default PTF-A3C "
                "reaches A3C's final return in ≤ 0.6× A3C's env steps",),
        notes=f"{R10_NOTE} A3C's and the default's runs (a constant 3e-4) are "
              f"{shared_with}'s (\"{PINBALL_R10}\" there). \"{DEFAULT} lr 2e-3 anneal\" is "
              "the default since round 17. `--lr-anneal linear`: lr·(1 − env steps / budget).")


def _round17_main_job() -> Figure:
    """Round 17's larger annealed rate at the main job's settings (2 workers, 2M env steps on
    pinball-g′): does it hold with two Hogwild workers pushing to the shared actor and critic?
    A3C's and the default's runs are main-job's."""
    default = ROUND10_DEFAULT
    return Figure(
        name="h17-main-job", paper="extra", task="pinball-gprime",
        title="Round 17 at the main job's settings: the default PTF-A3C with a larger "
              "learning rate annealed to 0, 2 workers (docs/TRANSFER.md)",
        methods={"A3C": A3C, DEFAULT: default,
                 f"{DEFAULT} lr 1e-3 anneal": _annealed(default, 1e-3),
                 f"{DEFAULT} lr 2e-3 anneal": _annealed(default, 2e-3)},
        panels=(("A3C, the default, the default with lr 1e-3 or 2e-3 annealed",
                 ("A3C", DEFAULT, f"{DEFAULT} lr 1e-3 anneal", f"{DEFAULT} lr 2e-3 anneal")),),
        budget=2_000_000, seeds=10, workers=2, metric="success_rate",
        claims=("(round 17) With lr 2e-3 annealed to 0, within the main job's budget PTF-A3C's "
                "success rate rises above A3C's",),
        notes=f"{R10_NOTE} The main job's settings: task pinball-gprime, 2 workers, 2M env "
              f"steps. A3C's and the default's runs (a constant 3e-4) are main-job's "
              f"(\"{PINBALL_R10}\" there); \"{DEFAULT} lr 2e-3 anneal\" is the default since "
              "round 17, and main-job's \"PTF-A3C default\" shares its runs.")


def _round10(name: str, task: str) -> Figure:
    """A3C, pinball's former default and round 10's hypotheses at fig8/fig9's budget (1M env
    steps): a figure of its own, as the 500k hypothesis figures keep their budget. H21 is the
    default now; fig8 and fig9 share its runs."""
    hypotheses = _hypotheses("h-" + task, task, 500_000).methods
    methods = {"A3C": A3C, FORMER_DEFAULT: PINBALL_RELATIVE,
               **{m: hypotheses[m] for m in ROUND10 + ROUND11 + ROUND12}}
    return Figure(
        name=name, paper="extra", task=task,
        title=f"Rounds 10–12 on {task}: PTF-PPO's rate of termination steps, f on the budget "
              "clock, the relative scale's share, f sooner, the mean only "
              "(docs/TRANSFER.md, H20–H26)",
        methods=methods,
        panels=(("A3C, the former default, H20 (λ = 1), H21 (λ = 0.3, the default now), "
                 "H22 (λ = 0.1)", ("A3C", FORMER_DEFAULT) + ROUND10),
                ("round 11: H21, and f halving at a quarter (H23) or an eighth (H24) of the "
                 "budget", ("A3C", ROUND10[1]) + ROUND11),
                ("round 12: H21, and imitating the mean only at λ = 0.3 (H25) or 1 (H26)",
                 ("A3C", ROUND10[1]) + ROUND12)),
        budget=1_000_000, seeds=10,
        claims=("(H21, pinball's default) PTF-A3C's AUC and final return are at or above A3C's",)
        + (("(round 11) With f halving sooner (H23, H24) PTF-A3C reaches A3C's final return "
            "sooner than H21",
            "(round 12) Imitating the mean only (H25, H26), PTF-A3C reaches A3C's final return "
            "sooner than H21") if task == "pinball-g" else ()))


def _hypotheses(name: str, task: str, budget: int) -> Figure:
    methods = {"A3C": A3C, "PTF-A3C": PTF_A3C,
               **{k: {**PTF_A3C, **v} for k, v in HYPOTHESES.items()},
               "A3C authors preset": {**A3C, "preset": "authors"},
               "A3C sparse reward": {**A3C, "reward": "sparse"},
               "A3C clipped log π": {**A3C, "log_prob_of": "clipped"},
               "A3C std max 1": {**A3C, "std_max": 1.0}}
    extra_panels = ()
    if task == "pinball-g":  # a diagnosis: the source g is close to, alone (no option to choose)
        g1 = {"sources": ["sources/pinball-G1.pt"]}
        methods["PTF-A3C G1 only"] = {**PTF_A3C, **g1}
        methods["PTF-A3C G1 only relative budget clock"] = {
            **PTF_A3C, **g1, "transfer_scale": "relative", "transfer_clock": "budget"}
        methods["PTF-A3C G1 only relative budget clock mean only"] = {
            **methods["PTF-A3C G1 only relative budget clock"], "imitate_mean_only": True}
        methods["PTF-A3C G1 only relative value gate"] = {
            **PTF_A3C, **g1, "transfer_scale": "relative", "transfer_gate": "value"}
        methods["PTF-A3C G1 only relative eighth clock mean ≤ 0.9"] = {
            **methods["PTF-A3C G1 only relative budget clock"], "f_decay": 0.004,
            "source_mean_limit": 0.9}
        # Both suspects of finding 13 removed: π's σ left alone and its mean kept unsaturated.
        methods["PTF-A3C G1 only relative eighth clock mean only ≤ 0.9"] = {
            **methods["PTF-A3C G1 only relative eighth clock mean ≤ 0.9"],
            "imitate_mean_only": True}
        for clock, c in (("quarter", 0.002), ("eighth", 0.004)):
            methods[f"PTF-A3C G1 only relative {clock} clock"] = {
                **methods["PTF-A3C G1 only relative budget clock"], "f_decay": c}
            methods[f"PTF-A3C G1 only relative {clock} clock mean only"] = {
                **methods[f"PTF-A3C G1 only relative {clock} clock"], "imitate_mean_only": True}
        extra_panels = (("G1 alone as the only source",
                         ("A3C", "PTF-A3C", "PTF-A3C G1 only",
                          "PTF-A3C G1 only relative budget clock",
                          "PTF-A3C G1 only relative budget clock mean only")),
                         ("G1 alone on the eighth clock (round 3)",
                          ("A3C", "PTF-A3C G1 only relative eighth clock",
                           "PTF-A3C G1 only relative eighth clock mean only",
                           "PTF-A3C G1 only relative eighth clock mean ≤ 0.9",
                           "PTF-A3C G1 only relative eighth clock mean only ≤ 0.9",
                           "PTF-A3C G1 only relative value gate")))
    domain = task.split("-")[0]
    # Round 6: Alg. 1's absolute term, never more than 4× the policy gradient (finding 37: the
    # grid's absolute term is ~4× it early; pinball's 37× to 2,000×).
    methods["PTF-A3C capped"] = {**PTF_A3C, "transfer_scale": "capped"}
    # Round 7: the option values could not tell the options apart (finding 33): with the active
    # option trained on every transition, each Q(s, o) learns π's value, not its source's. Alg. 2
    # l. 3 read literally trains an option only where its source selects a.
    methods["PTF-A3C literal mask"] = {**PTF_A3C, "mask_active": "selected"}
    # An option that is π itself (--self-option): nothing imitated while it is active, and a
    # source is chosen only where its value (from its own actions: the literal mask) beats π's.
    methods["PTF-A3C self option"] = {**PTF_A3C, "self_option": True}
    methods["PTF-A3C self option literal mask"] = {**PTF_A3C, "self_option": True,
                                                   "mask_active": "selected"}
    if domain in ("grid", "pinball"):  # round 5: Deep-CAPS's primitives among PTF's options
        with_primitives = {"sources": sources_with_primitives(domain)}
        methods["PTF-A3C with primitives"] = {**PTF_A3C, **with_primitives}
        methods["PTF-A3C value gate with primitives"] = {**PTF_A3C, **with_primitives,
                                                         "transfer_gate": "value"}
        methods["PTF-A3C relative with primitives"] = {**PTF_A3C, **with_primitives,
                                                       "transfer_scale": "relative"}
        methods["PTF-A3C capped with primitives"] = {**PTF_A3C, **with_primitives,
                                                     "transfer_scale": "capped"}
        # Round 10: in pinball's default runs β of the active option is 0.92 by 100k steps and
        # 0.99 by 400k, so f(β_o, t) = f(t)(1 − β) shuts imitation off early; PTF-PPO's β stays
        # at 0.5–0.8 and its weight at ~0.45 until f(t) decays. PTF-PPO takes one Eq. (5) step
        # per 512 transitions, PTF-A3C one per 32: H18 gives PTF-A3C PTF-PPO's rate, H19
        # drops the (1 − β) factor (the authors' f(t)).
        methods["PTF-A3C relative with primitives β batch 512"] = {
            **methods["PTF-A3C relative with primitives"], "termination_batch": 512}
        methods["PTF-A3C relative with primitives f(t)"] = {
            **methods["PTF-A3C relative with primitives"], "transfer_weight": "time"}
        # ... with H18 β stays near 0.5, but f(t) counts episodes, and PTF-A3C's pinball
        # episodes stay long (~220 steps at 450k): f is still 0.97 there, and imitation keeps
        # π's σ at the sources' (entropy 2.3–2.5; PTF-PPO's falls to −0.2 once its f decays).
        # H20: f on the budget clock (halves at half the budget, whatever the episodes).
        methods["PTF-A3C relative with primitives β batch 512 budget clock"] = {
            **methods["PTF-A3C relative with primitives β batch 512"], "transfer_clock": "budget"}
        # H21: the relative scale sizes L_H's gradient by the policy gradient's norm; on a
        # 32-step rollout that norm may be mostly noise (not measured), which cancels over
        # updates while L_H's pull does not (PTF-PPO's minibatches are 128 steps). A smaller
        # share, and H22 a smaller one still.
        methods["PTF-A3C relative λ=0.3 with primitives β batch 512 budget clock"] = {
            **methods["PTF-A3C relative with primitives"], **ROUND10_ADDS}
        methods["PTF-A3C relative λ=0.1 with primitives β batch 512 budget clock"] = {
            **methods["PTF-A3C relative with primitives β batch 512 budget clock"],
            "imitation_coef": 0.1}
        # Round 11: H21's return is flat while f(β_o, t) is on (0.12–0.15 from 300k to 500k
        # steps on g) and climbs past A3C's once f has faded (500k–800k). H23 and H24 let f
        # halve at a quarter and at an eighth of the budget, to see whether the climb comes
        # sooner with it.
        for clock, decay in (("quarter", 0.002), ("eighth", 0.004)):
            methods[f"PTF-A3C relative λ=0.3 with primitives β batch 512 {clock} clock"] = {
                **methods["PTF-A3C relative λ=0.3 with primitives β batch 512 budget clock"],
                "f_decay": decay}
        # Round 12: while f is on, H21's π is wider than A3C's (σ ≈ 1.0 against 0.65 over the
        # first 250k steps on g′). The cross-entropy's optimum for π's σ is
        # √(σ_o² + (μ_o − μ)²), so imitating options whose means differ widens π to cover them,
        # and π's actions stray from the option it imitates. H25 imitates the mean only (σ
        # left to the policy gradient), H26 the same with the full share λ = 1.
        for coef in (0.3, 1):
            methods[f"PTF-A3C relative λ={coef} with primitives β batch 512 budget clock "
                    "mean only"] = {
                **methods["PTF-A3C relative λ=0.3 with primitives β batch 512 budget clock"],
                "imitation_coef": float(coef), "imitate_mean_only": True}
        methods["PTF-A3C capped at 1 with primitives"] = {
            **methods["PTF-A3C capped with primitives"], "transfer_cap": 1.0}
        methods["PTF-A3C literal mask with primitives"] = {
            **methods["PTF-A3C with primitives"], "mask_active": "selected"}
        methods["PTF-A3C self option with primitives"] = {**methods["PTF-A3C with primitives"],
                                                         "self_option": True}
        # The option values of pinball's runs end 2–900× above π's V(s) and within 2.5 % of
        # each other (docs/TRANSFER.md, finding 44): the max in U overestimates; Double-DQN's
        # max (the authors' choice) is the usual remedy.
        methods["PTF-A3C self option with primitives double max"] = {
            **methods["PTF-A3C self option with primitives"], "double_max": True}
        methods["PTF-A3C self option literal mask with primitives double max"] = {
            **methods["PTF-A3C self option with primitives double max"],
            "mask_active": "selected"}
        methods["PTF-A3C self option literal mask with primitives"] = {
            **methods["PTF-A3C literal mask with primitives"], "self_option": True}
        # ... with ε on the budget clock: pinball's 500-step episodes keep ε above 0.5 for 200k
        # steps, so the options are chosen at random for most of the run whatever their values.
        methods["PTF-A3C self option literal mask with primitives ε budget"] = {
            **methods["PTF-A3C self option literal mask with primitives"],
            "epsilon_clock": "budget"}
        # Round 8: the option values separate only if an option's value is learned from its own
        # source's behaviour; here the sources act in a share of the episodes (Deep-CAPS's
        # execution), π learning nothing from them (docs/TRANSFER.md, H14).
        executed = {"execute_options": 0.2}
        methods["PTF-A3C self option executed"] = {**PTF_A3C, "self_option": True, **executed}
        methods["PTF-A3C self option executed with primitives"] = {
            **methods["PTF-A3C self option with primitives"], **executed}
        methods["PTF-A3C value gate literal mask executed with primitives"] = {
            **methods["PTF-A3C value gate with primitives"], "mask_active": "selected",
            **executed}
        # ... with ξ adaptive: with ξ = 0.001 β rose to 0.99 on pinball, so every option lasted
        # one step and its value was that of one action, then the best option's: no source's
        # route could show in it. The authors' gap keeps the best option running.
        methods["PTF-A3C self option executed with primitives ξ adaptive"] = {
            **methods["PTF-A3C self option executed with primitives"], "xi": "adaptive"}
        methods["PTF-A3C self option executed ξ adaptive"] = {
            **methods["PTF-A3C self option executed"], "xi": "adaptive"}
        # ... with ξ half the spread of the option values (H16): the upper half of the options
        # keeps running, so an executed source's value is that of its route, not of one push.
        methods["PTF-A3C self option executed with primitives ξ spread"] = {
            **methods["PTF-A3C self option executed with primitives"], "xi": "spread"}
        methods["PTF-A3C self option with primitives ξ spread"] = {
            **methods["PTF-A3C self option with primitives"], "xi": "spread"}
        # ... and π imitating the options as they act (H15): Deep-CAPS's behaviour early (its
        # success rate reached 0.97-1.0 on pinball by 400k steps), π's own as f decays within
        # the budget; f without (1 − β), β being near 1 with one-step options.
        methods["PTF-A3C executed imitated budget clock with primitives"] = {
            **methods["PTF-A3C with primitives"], "execute_options": 1.0,
            "imitate_executed": True, "transfer_clock": "budget", "transfer_weight": "time"}
        methods["PTF-A3C relative literal mask with primitives"] = {
            **methods["PTF-A3C relative with primitives"], "mask_active": "selected"}
        # Round 6: a stronger share (the grid's transfer needs imitation above the gradient).
        for lam in (3.0, 10.0):
            methods[f"PTF-A3C relative λ={lam:g} with primitives"] = {
                **methods["PTF-A3C relative with primitives"], "imitation_coef": lam}
        extra_panels += (("round 5: the primitive policies among the options",
                          ("A3C", "PTF-A3C", "PTF-A3C with primitives",
                           "PTF-A3C value gate with primitives",
                           "PTF-A3C relative with primitives")),
                         ("round 6: the relative scale's share λ, with the primitives",
                          ("A3C", "PTF-A3C relative with primitives",
                           "PTF-A3C relative λ=3 with primitives",
                           "PTF-A3C relative λ=10 with primitives")),
                         ("round 6: the absolute term capped at 4× the policy gradient",
                          ("A3C", "PTF-A3C", "PTF-A3C capped", "PTF-A3C capped with primitives",
                           "PTF-A3C capped at 1 with primitives",
                           "PTF-A3C relative with primitives")),
                         ("round 7: each option's value from its own source's actions only",
                          ("A3C", "PTF-A3C", "PTF-A3C literal mask",
                           "PTF-A3C literal mask with primitives",
                           "PTF-A3C relative with primitives",
                           "PTF-A3C relative literal mask with primitives")),
                         ("round 7: an option that is π itself",
                          ("A3C", "PTF-A3C", "PTF-A3C self option",
                           "PTF-A3C self option with primitives",
                           "PTF-A3C self option literal mask",
                           "PTF-A3C self option literal mask with primitives",
                           "PTF-A3C self option literal mask with primitives ε budget",
                           "PTF-A3C relative with primitives")),
                         ("round 7: Double-DQN's max in U (the option values overestimate)",
                          ("A3C", "PTF-A3C self option with primitives",
                           "PTF-A3C self option with primitives double max",
                           "PTF-A3C self option literal mask with primitives",
                           "PTF-A3C self option literal mask with primitives double max")))
        extra_panels += (("round 8: the sources act in a fifth of the episodes (their values "
                          "learned from their own actions)",
                          ("A3C", "PTF-A3C self option", "PTF-A3C self option executed",
                           "PTF-A3C self option with primitives",
                           "PTF-A3C self option executed with primitives",
                           "PTF-A3C value gate literal mask executed with primitives",
                           "PTF-A3C self option executed with primitives ξ adaptive",
                           "PTF-A3C self option executed ξ adaptive",
                           "PTF-A3C executed imitated budget clock with primitives",
                           "PTF-A3C self option executed with primitives ξ spread",
                           "PTF-A3C self option with primitives ξ spread")),)
    if task.startswith("pinball"):  # round 4: the gate where V(s) starts at 0, not below
        extra_panels += (("round 4: the value gate on the sparse reward (compare success rates)",
                          ("A3C", "PTF-A3C value gate", "A3C sparse reward",
                           "PTF-A3C value gate sparse reward")),)
    if task.startswith("reacher"):  # round 4: sources whose σ saturated or collapsed
        # Round 8: the authors' preset beats A3C here (finding 42); which of its settings pays?
        # Its transfer (λ, f, ξ, option network, ε, terminations) on this project's A3C (the
        # network, lr, entropy and log π of the defaults), and its λ alone.
        methods["PTF-A3C authors' transfer, our A3C"] = {
            **PTF_A3C, "preset": "authors", "hidden": 64, "hidden_layers": 2,
            "activation": "relu", "lr": 3e-4, "entropy_coef": 1e-4, "log_prob_of": "sampled"}
        methods["PTF-A3C λ=0.001"] = {**PTF_A3C, "imitation_coef": 0.001}
        # ... neither came near the preset on seed 1: the preset with one of its A3C settings
        # put back to this project's, on seed 2 (where A3C with the preset fails and PTF-A3C
        # with it learns T).
        methods["PTF-A3C authors preset, our network"] = {
            **PTF_A3C, "preset": "authors", "hidden": 64, "hidden_layers": 2, "activation": "relu"}
        methods["PTF-A3C authors preset, lr 3e-4"] = {**PTF_A3C, "preset": "authors", "lr": 3e-4}
        # ... the network was what mattered (seed 1): the authors' one (1 × 256, relu6) alone,
        # under A3C and the paper's PTF-A3C.
        authors_net = {"hidden": 256, "hidden_layers": 1, "activation": "relu6"}
        methods["A3C authors' network"] = {**A3C, **authors_net}
        methods["PTF-A3C authors' network"] = {**PTF_A3C, **authors_net}
        # Round 9: the preset is reacher's default, and its λ = 0.001 a scale of the reward;
        # the relative scale (L_H's gradient at λ × the policy gradient's norm) in its place.
        methods["PTF-A3C authors preset, relative"] = {
            **PTF_A3C, "preset": "authors", "transfer_scale": "relative", "imitation_coef": 1.0}
        extra_panels = (("round 4: mean-only imitation and the σ ceiling",
                         ("A3C", "PTF-A3C relative λ=0.1 ξ adaptive budget clock",
                          "PTF-A3C relative λ=0.1 ξ adaptive budget clock mean only σ ≥ 0.1",
                          "PTF-A3C σ ≤ 0.5",
                          "PTF-A3C relative λ=0.1 ξ adaptive budget clock σ ≤ 0.5",
                          "PTF-A3C relative λ=0.1 ξ adaptive budget clock σ ≤ 0.5 mean ≤ 0.9")),
                        ("round 5: π's σ bounded (--std-max 1), log π of the clipped action",
                         ("A3C", "A3C std max 1", "PTF-A3C clipped log π", "PTF-A3C std max 1",
                          "PTF-A3C relative λ=0.1 ξ adaptive budget clock",
                          "PTF-A3C relative λ=0.1 ξ adaptive budget clock std max 1")),
                        ("round 8: which of the authors' settings pays",
                         ("A3C", "PTF-A3C", "PTF-A3C authors' transfer, our A3C",
                          "PTF-A3C λ=0.001", "PTF-A3C authors preset, our network",
                          "PTF-A3C authors preset, lr 3e-4", "A3C authors' network",
                          "PTF-A3C authors' network")),
                        ("round 9: the authors' preset with the relative scale (scale-free)",
                         ("A3C", "PTF-A3C authors preset", "PTF-A3C authors preset, relative")))
    return Figure(
        name=name, paper="extra", task=task,
        title=f"Hypotheses for a PTF-A3C default that transfers, {task} (exploration)",
        methods=methods,
        panels=(("A3C, PTF-A3C, the relative scale, adaptive ξ",
                 ("A3C", "PTF-A3C", "PTF-A3C relative", "PTF-A3C relative ξ adaptive")),
                ("the budget clock, per-transition terminations, a smaller share",
                 ("A3C", "PTF-A3C relative ξ adaptive",
                  "PTF-A3C relative ξ adaptive budget clock",
                  "PTF-A3C relative ξ adaptive budget clock β per transition",
                  "PTF-A3C relative λ=0.1 ξ adaptive budget clock")),
                ("f halving at a quarter of the budget",
                 ("A3C", "PTF-A3C relative ξ adaptive budget clock",
                  "PTF-A3C relative ξ adaptive quarter clock",
                  "PTF-A3C relative λ=0.1 ξ adaptive quarter clock",
                  "PTF-A3C relative λ=10 ξ adaptive quarter clock")),
                ("ξ relative to the option values",
                 ("A3C", "PTF-A3C relative ξ adaptive budget clock",
                  "PTF-A3C relative ξ relative budget clock",
                  "PTF-A3C relative λ=10 ξ adaptive quarter clock",
                  "PTF-A3C relative λ=10 ξ relative quarter clock ε budget")),
                ("round 2: options greedy early (ε on the budget clock)",
                 ("A3C", "PTF-A3C relative λ=0.1 ξ adaptive quarter clock",
                  "PTF-A3C relative ξ adaptive quarter clock ε budget",
                  "PTF-A3C relative λ=0.3 ξ adaptive quarter clock ε budget",
                  "PTF-A3C relative ξ adaptive budget clock ε budget",
                  "PTF-A3C relative λ=0.1 ξ adaptive quarter clock ε budget")),
                ("round 3: imitating the source's mean only",
                 ("A3C", "PTF-A3C relative λ=0.3 ξ adaptive quarter clock ε budget",
                  "PTF-A3C relative λ=0.3 ξ adaptive quarter clock ε budget mean only",
                  "PTF-A3C relative ξ adaptive quarter clock ε budget",
                  "PTF-A3C relative ξ adaptive quarter clock ε budget mean only")),
                ("round 3: the eighth clock, the source's mean ≤ 0.9, the value gate",
                 ("A3C", "PTF-A3C no transfer", "PTF-A3C relative ξ adaptive eighth clock fast ε",
                  "PTF-A3C relative ξ adaptive eighth clock fast ε mean only",
                  "PTF-A3C relative ξ adaptive eighth clock fast ε mean ≤ 0.9",
                  "PTF-A3C relative value gate")),
                ("round 4: the value gate on the paper's scale, the relative scale alone and "
                 "with λ = 10",
                 ("A3C", "PTF-A3C", "PTF-A3C relative", "PTF-A3C value gate",
                  "PTF-A3C relative λ=10")),
                ("the authors' configuration (its own reward: compare success rates)",
                 ("A3C authors preset", "PTF-A3C authors preset"))) + extra_panels,
        budget=budget, seeds=2, optimum=(GRID_OPTIMUM["W_prime" if "Wprime" in task else "W"]
                                      if task.startswith("grid") else None),
        # The authors' preset trains pinball on its own reward: the success rate compares all.
        metric="success_rate" if task.startswith("pinball") else "discounted_return",
        claims=("A PTF-A3C variant ends at or above A3C (AUC and final return)",),
        notes="Exploration at a short budget and 2 seeds (docs/TRANSFER.md has the hypotheses).")


FIGURES: dict[str, Figure] = {f.name: f for f in [
    _three_pairs("fig3", "Figure 3", "Average discounted return on task g, grid world W",
                 "grid-g", "grid", GRID_OPTIMUM["W"]),
    _three_pairs("fig4", "Figure 4", "Average discounted return on task g′, grid world W",
                 "grid-gprime", "grid", GRID_OPTIMUM["W"]),
    _three_pairs("fig5", "Figure 5", "Average discounted return on task g′, grid world W′ "
                 "(sources trained on W)", "grid-Wprime-gprime", "grid",
                 GRID_OPTIMUM["W_prime"],
                 notes="The shipped grid sources were trained on map W."),
    Figure(
        name="fig6", paper="Figure 6", task="grid-g",
        title="PTF-A3C and Deep-CAPS on task g, grid world W, with imperfect sources",
        methods={"PTF-A3C": {**PTF_A3C, "sources": IMPERFECT_GRID},
                 "Deep-CAPS": {**CAPS, "sources": IMPERFECT_GRID}, "A3C": A3C,
                 DEFAULT: {**default_method("grid"), "sources": IMPERFECT_GRID}},
        panels=(PAIRS_CAPS, ("A3C vs PTF-A3C (imperfect sources)", ("A3C", "PTF-A3C")),
                ("A3C vs this project's default PTF-A3C (imperfect sources)",
                 ("A3C", DEFAULT, "Deep-CAPS"))),
        budget=BUDGET["grid"], seeds=SEEDS["grid"], optimum=GRID_OPTIMUM["W"],
        claims=("With imperfect sources PTF-A3C ends above Deep-CAPS",
                "With imperfect sources PTF-A3C does not end below A3C (no negative transfer)",
                "(this project's default) With imperfect sources PTF-A3C ends above Deep-CAPS "
                "and not below A3C"),
        notes="Sources: sources/imperfect/grid-G*.pt (40–70 % success). A3C is an extra panel "
              "for the no-negative-transfer claim (its runs are shared with fig3)."),
    _three_pairs("fig8", "Figure 8", "Average discounted return on task g, pinball",
                 "pinball-g", "pinball",
                 claims_extra=("Deep-CAPS ends above A3C and PPO (target close to a source)",
                               *PINBALL_CLAIMS, AUTHORS_CLAIM),
                 claims_last=PINBALL_PPO_CLAIMS, **PINBALL_EXTRAS),
    _three_pairs("fig9", "Figure 9", "Average discounted return on task g′, pinball",
                 "pinball-gprime", "pinball",
                 claims_extra=("Deep-CAPS fails (target far from every source)",
                               *PINBALL_CLAIMS, AUTHORS_CLAIM),
                 claims_last=PINBALL_PPO_CLAIMS, **PINBALL_EXTRAS),
    *(Figure(
        name=f"{fig}-long", paper="extra", task=task,
        title=f"The long view: A3C and the default PTF-A3C on task {goal}, pinball, to 5M env "
              "steps",
        methods={"A3C": A3C, DEFAULT: default_method("pinball"), PINBALL_R10: ROUND10_DEFAULT},
        panels=(DEFAULT_PANEL, R10_PANEL), budget=5_000_000, seeds=3,
        claims=("After its imitation phase PTF-A3C reaches A3C's level within 5M env steps",),
        notes="The authors trained pinball for 20,000 episodes (up to 10M env steps). The "
              "default's f(t) runs on the budget clock and halves at half of it (2.5M env "
              "steps here), and its learning rate falls linearly from 2e-3 to 0 over the "
              "budget, so it is above 1e-3 for the first 2.5M steps. The weight "
              "f(β_o, t) = f(t)(1 − β) is below 0.05 from 1.75–2.5M steps on in every seed of "
              "the default (docs/TRANSFER.md, finding 74) and from 1.5–1.75M in those of the "
              "default of rounds 10–17, with β of the active option at 0.90–0.98 in both "
              "(findings 65, 66, 74): the runs show where the curves go once imitation has ended. "
              f"`python -m experiments plot {fig}-long --metric transfer_weight` draws it.")
      for fig, task, goal in (("fig8", "pinball-g", "g"), ("fig9", "pinball-gprime", "g′"))),
    Figure(
        name="main-job", paper="extra", task="pinball-gprime",
        title="The README's main job: `python launch.py --workers 2 --env pinball`, against "
              "`--algo a3c`",
        methods={"A3C": A3C, "PTF-A3C": PTF_A3C, DEFAULT: default_method("pinball"),
                 FORMER_DEFAULT: PINBALL_RELATIVE, PINBALL_R10: ROUND10_DEFAULT},
        panels=(("A3C vs the default PTF-A3C", ("A3C", DEFAULT)),
                ("A3C vs the paper's PTF-A3C (`--preset paper`)",
                 ("A3C", "PTF-A3C")),
                ("A3C vs the defaults before round 10 (the relative scale with the primitive "
                 "options) and of rounds 10–17 (adds `--termination-batch 512 --transfer-clock "
                 "budget --imitation-coef 0.3`; the default adds `--lr 2e-3 --lr-anneal "
                 "linear`)", ("A3C", FORMER_DEFAULT, PINBALL_R10, DEFAULT))),
        budget=2_000_000, seeds=10, workers=2, metric="success_rate",
        claims=("Within the default budget PTF-A3C's success rate rises above A3C's",),
        notes="The main job's settings: task pinball-gprime, 2 workers, 2M env steps (the "
              "defaults); the success rate over the last 100 episodes is what its progress line "
              "shows."),
    Figure(
        name="fig10", paper="Figure 10", task="reacher-T", title="PTF on reacher (task T)",
        methods={"A3C": A3C, "PTF-A3C": PTF_A3C, "PPO": PPO, "PTF-PPO": PTF_PPO,
                 **AUTHORS_PRESET},
        panels=(PAIRS_A3C, PAIRS_PPO, AUTHORS_PANEL,
                ("A3C vs this project's default PTF-A3C (on reacher: the authors' preset)",
                 ("A3C", "PTF-A3C authors preset"))), budget=BUDGET["reacher"],
        seeds=SEEDS["reacher"],
        claims=("PTF-A3C reaches a higher return than A3C",
                "PTF-PPO reaches a higher return than PPO", AUTHORS_CLAIM, *DEFAULT_CLAIMS),
        notes="On reacher the default PTF-A3C is the authors' preset (a3c_ptf/presets.py): its "
              "runs are the 'PTF-A3C authors preset' ones."),
    Figure(
        name="fig11", paper="Figure 11", task="grid-g",
        title="Influence of the weighting factor f(β_o, t) (Eq. (7)) on PTF-A3C, task g, W",
        methods={"A3C": A3C, "PTF-A3C": PTF_A3C,
                 "PTF-A3C f(t)": {**PTF_A3C, "transfer_weight": "time"},
                 "PTF-A3C constant": {**PTF_A3C, "transfer_weight": "constant"}},
        panels=(("f(β,t) vs f(t) vs constant vs A3C",
                 ("A3C", "PTF-A3C", "PTF-A3C f(t)", "PTF-A3C constant")),),
        budget=BUDGET["grid"], seeds=SEEDS["grid"], optimum=GRID_OPTIMUM["W"],
        claims=("Without f (constant weight) the imitation helps early but ends sub-optimal",
                "f(β_o, t) gives the best transfer"),
        notes="A3C and PTF-A3C runs are shared with fig3 (same task, settings and seeds)."),
    Figure(
        name="fig12", paper="Figure 12", task="grid-gprime",
        title="Option switch frequency (switches per step) over training, task g′, W",
        methods={"PTF-A3C": PTF_A3C, "PTF-PPO": PTF_PPO},
        panels=(("PTF-A3C", ("PTF-A3C",)), ("PTF-PPO", ("PTF-PPO",))),
        budget=BUDGET["grid"], seeds=SEEDS["grid"], metric="option_switch_frequency",
        claims=("The option switch frequency falls quickly and settles (PTF-A3C)",
                "The option switch frequency falls quickly and settles (PTF-PPO)"),
        notes="The paper does not say which task; we use g′ on W (the authors' target), so "
              "the runs are shared with fig4."),
    _sensitivity(),
    _hypotheses("h-pinball-gprime", "pinball-gprime", 500_000),
    _hypotheses("h-pinball-g", "pinball-g", 500_000),
    _round10("h10-pinball-g", "pinball-g"),
    _round10("h10-pinball-gprime", "pinball-gprime"),
    _round13(),
    _round14("h14-pinball-g", "pinball-g"),
    _round15("h15-pinball-g", "pinball-g"),
    _round16("h16-pinball-g-long", "pinball-g"),
    _round17("h17-pinball-g", "pinball-g"),
    _round17("h17-pinball-gprime", "pinball-gprime"),
    _round17_main_job(),
    _hypotheses("h-grid-gprime", "grid-gprime", 300_000),
    _hypotheses("h-grid-Wprime-gprime", "grid-Wprime-gprime", 300_000),
    _hypotheses("h-grid-g", "grid-g", 300_000),
    _hypotheses("h-reacher-T", "reacher-T", 1_000_000),
]}


def get_figure(name: str) -> Figure:
    """The figure called ``name``; a ValueError listing the names if there is none."""
    try:
        return FIGURES[name]
    except KeyError:
        raise ValueError(f"unknown figure {name!r}; allowed: {', '.join(FIGURES)}") from None
