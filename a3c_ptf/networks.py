"""Actor, critic and option network (the paper's appendix, "Network structure")."""
from __future__ import annotations

import gymnasium
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.distributions import Categorical, Distribution, Normal

ACTIVATIONS: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "relu6": nn.ReLU6, "tanh": nn.Tanh}
# The same activations as plain functions, for the single-observation fast path of Actor.act.
_FUNCTIONAL = {"relu": torch.relu, "relu6": F.relu6, "tanh": torch.tanh}

# Lower bound of the Gaussian standard deviation: softplus(linear) + 1e-5 (state-dependent, as the
# authors' code).
MIN_STD = 1e-5

# The activations in numpy, for the per-step inference of the rollout loop (NumpyForward).
_NUMPY = {"relu": lambda h: np.maximum(h, 0.0), "relu6": lambda h: np.clip(h, 0.0, 6.0),
          "tanh": np.tanh}


class NumpyForward:
    """A module's linear layers as numpy views, for one observation at a time in the rollout loop.

    torch's per-call overhead (~30 µs) dwarfs a 64-unit MLP; numpy on the same memory costs a
    quarter of that. The arrays alias the parameters, so in-place updates (``copy_parameters_``,
    ``ParameterStore.pull_into``) show through without rebuilding anything.
    """

    def __init__(self, linears: list[nn.Linear], activation: str, heads: dict[str, nn.Linear]):
        def view(layer):
            return layer.weight.detach().numpy().T, layer.bias.detach().numpy()

        self.layers = [view(layer) for layer in linears]
        self.heads = {name: view(layer) for name, layer in heads.items()}
        self.activation = _NUMPY[activation]

    def __call__(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        h = np.asarray(obs, dtype=np.float32)
        for w, b in self.layers:
            h = self.activation(h @ w + b)
        return {name: h @ w + b for name, (w, b) in self.heads.items()}


def _activation(name: str) -> type[nn.Module]:
    """Look up an activation by name (ReLU by default: the paper names none; the authors: relu6)."""
    try:
        return ACTIVATIONS[name]
    except KeyError:
        raise ValueError(f"activation={name!r} is unknown; allowed: {sorted(ACTIVATIONS)}") from None


def trunk(in_dim: int, hidden: tuple[int, ...], activation: str = "relu") -> nn.Sequential:
    """Hidden layers only, each followed by the activation (the shared bodies)."""
    act = _activation(activation)
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(in_dim, width), act()]
        in_dim = width
    return nn.Sequential(*layers)


def mlp(in_dim: int, hidden: tuple[int, ...], out_dim: int, activation: str = "relu") -> nn.Sequential:
    """Fully connected net with a linear output layer (appendix: 2 × 64 actor / critic)."""
    body = trunk(in_dim, hidden, activation)
    last = hidden[-1] if hidden else in_dim
    return nn.Sequential(*body, nn.Linear(last, out_dim))


def _width(in_dim: int, hidden: tuple[int, ...]) -> int:
    return hidden[-1] if hidden else in_dim


class Actor(nn.Module):
    """Policy π(a|s): softmax (Discrete) or state-dependent Gaussian (Box) head (appendix)."""

    def __init__(
        self,
        obs_dim: int,
        action_space: gymnasium.spaces.Discrete | gymnasium.spaces.Box,
        hidden: tuple[int, ...] = (64, 64),
        activation: str = "relu",
    ) -> None:
        super().__init__()
        if isinstance(action_space, gymnasium.spaces.Discrete):
            self.discrete = True
            self.action_dim = int(action_space.n)
        elif isinstance(action_space, gymnasium.spaces.Box) and len(action_space.shape) == 1:
            self.discrete = False
            self.action_dim = int(action_space.shape[0])
        else:
            raise ValueError(f"action_space={action_space!r} is unsupported; allowed: Discrete or 1-D Box")
        self.obs_dim = int(obs_dim)
        self.trunk = trunk(obs_dim, tuple(hidden), activation)
        # act() calls F.linear on these layers directly: nn.Module.__call__ costs ~10 of ~45 µs.
        self._linears = [m for m in self.trunk if isinstance(m, nn.Linear)]
        self._act_fn = _FUNCTIONAL[activation]
        self.activation = activation
        width = _width(obs_dim, tuple(hidden))
        if self.discrete:
            self.logits_head = nn.Linear(width, self.action_dim)
        else:
            self.mean_head = nn.Linear(width, self.action_dim)
            self.std_head = nn.Linear(width, self.action_dim)

    def _heads(self, obs: Tensor) -> tuple[Tensor, ...]:
        """(logits,) or (mean, std) for a batch (mean tanh, std softplus + 1e-5)."""
        h = self.trunk(obs)
        if self.discrete:
            return (self.logits_head(h),)
        return torch.tanh(self.mean_head(h)), F.softplus(self.std_head(h)) + MIN_STD

    def forward(self, obs: Tensor) -> Distribution:
        """π(·|s) for a batch [B, obs_dim]: Categorical or per-dimension Normal."""
        if self.discrete:
            (logits,) = self._heads(obs)
            return Categorical(logits=logits, validate_args=False)
        mean, std = self._heads(obs)
        return Normal(mean, std, validate_args=False)

    def log_prob(self, dist: Distribution, actions: Tensor) -> Tensor:
        """log π(a|s) per step [B], summed over action dimensions for the Gaussian (Alg. 1 l. 18)."""
        if self.discrete:
            return dist.log_prob(actions.long())
        return dist.log_prob(actions).sum(-1)

    def entropy(self, dist: Distribution) -> Tensor:
        """H(π(·|s)) per step [B], summed over action dimensions for the Gaussian (Alg. 1 l. 18)."""
        ent = dist.entropy()
        return ent if self.discrete else ent.sum(-1)

    def dist_params(self, obs: Tensor) -> tuple[Tensor, ...]:
        """(probs,) or (mean, std) for a batch: how a source policy is evaluated (for L_H)."""
        if self.discrete:
            (logits,) = self._heads(obs)
            return (torch.softmax(logits, dim=-1),)
        return self._heads(obs)

    @torch.no_grad()
    def act(self, obs: np.ndarray, generator: torch.Generator | None = None) -> np.ndarray | int:
        """Sample a ~ π(·|s) for one observation (Alg. 1 l. 8); continuous samples are unclipped."""
        h = torch.as_tensor(obs, dtype=torch.float32)
        for layer in self._linears:
            h = self._act_fn(F.linear(h, layer.weight, layer.bias))
        if self.discrete:
            probs = torch.softmax(F.linear(h, self.logits_head.weight, self.logits_head.bias), dim=-1)
            return int(torch.multinomial(probs, 1, generator=generator))
        mean = torch.tanh(F.linear(h, self.mean_head.weight, self.mean_head.bias))
        std = F.softplus(F.linear(h, self.std_head.weight, self.std_head.bias)) + MIN_STD
        noise = torch.randn(mean.shape, generator=generator)
        return (mean + std * noise).numpy()

    def numpy_sampler(self):
        """``act`` in numpy: a function ``(obs, rng: np.random.Generator) -> action`` (fast path).

        Same distribution as ``forward`` (tested); it reads this actor's parameters live.
        """
        if self.discrete:
            f = NumpyForward(self._linears, self.activation, {"logits": self.logits_head})

            def sample(obs, rng):
                z = f(obs)["logits"]
                c = np.cumsum(np.exp(z - z.max()))
                return int(np.searchsorted(c, rng.random() * c[-1], side="right"))
        else:
            f = NumpyForward(self._linears, self.activation,
                             {"mean": self.mean_head, "std": self.std_head})

            def sample(obs, rng):
                out = f(obs)
                mean = np.tanh(out["mean"])
                std = np.logaddexp(0.0, out["std"]) + MIN_STD  # softplus
                return (mean + std * rng.standard_normal(mean.shape)).astype(np.float32)
        return sample

    @torch.no_grad()
    def greedy(self, obs: np.ndarray) -> int | np.ndarray:
        """The most probable action for one observation: argmax or the Gaussian mean (evaluation)."""
        heads = self._heads(torch.as_tensor(obs, dtype=torch.float32))
        if self.discrete:
            return int(torch.argmax(heads[0]))
        return heads[0].numpy()


class Critic(nn.Module):
    """State value V(s), a separate MLP with one output (appendix)."""

    def __init__(self, obs_dim: int, hidden: tuple[int, ...] = (64, 64), activation: str = "relu") -> None:
        super().__init__()
        self.net = mlp(obs_dim, tuple(hidden), 1, activation)

    def forward(self, obs: Tensor) -> Tensor:
        """V(s) for a batch [B, obs_dim] -> [B]."""
        return self.net(obs).squeeze(-1)


class OptionNetwork(nn.Module):
    """Option values Q_o(s,·) and terminations β(s,·) on a shared 2 × 32 trunk (paper appendix)."""

    def __init__(
        self, obs_dim: int, n_options: int, hidden: tuple[int, ...] = (32, 32), activation: str = "relu",
        q_tanh: bool = False,
    ) -> None:
        super().__init__()
        self.n_options = int(n_options)
        self.activation = activation
        self.q_tanh = bool(q_tanh)  # Q through tanh, as the authors' code (values in (−1, 1))
        self.trunk = trunk(obs_dim, tuple(hidden), activation)
        width = _width(obs_dim, tuple(hidden))
        self.q_head = nn.Linear(width, self.n_options)
        self.beta_head = nn.Linear(width, self.n_options)

    def numpy_forward(self):
        """A function ``obs -> (q [n], beta [n])`` in numpy for one observation (fast path)."""
        linears = [m for m in self.trunk if isinstance(m, nn.Linear)]
        f = NumpyForward(linears, self.activation, {"q": self.q_head, "beta": self.beta_head})

        q_tanh = self.q_tanh

        def q_beta(obs):
            out = f(obs)
            q = np.tanh(out["q"]) if q_tanh else out["q"]
            return q, 1.0 / (1.0 + np.exp(-out["beta"]))
        return q_beta

    def forward(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """(q [B, n] linear (or tanh), beta [B, n] sigmoid) for a batch of observations."""
        h = self.trunk(obs)
        q = self.q_head(h)
        return (torch.tanh(q) if self.q_tanh else q), torch.sigmoid(self.beta_head(h))


def build_option_network(config, obs_dim: int, n_options: int) -> OptionNetwork:
    """The run's option network (``option_layers`` × ``option_hidden``): every site builds it here."""
    return OptionNetwork(obs_dim, n_options, hidden=(config.option_hidden,) * config.option_layers,
                         activation=config.activation, q_tanh=config.option_q_tanh)
