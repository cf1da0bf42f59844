"""Actor, critic and option network (the paper's appendix, "Network structure").

One builder for all of them: the activation table (each activation as a module, a torch function,
numpy and its numpy derivative, side by side), :func:`trunk` for the hidden layers and
:class:`NumpyForward`, the one numpy forward (and backward) of any of them.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import gymnasium
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.distributions import Categorical, Distribution, Normal

# Lower bound of the Gaussian standard deviation: softplus(linear) + 1e-5 (state-dependent, as the
# authors' code).
MIN_STD = 1e-5


@dataclass(frozen=True)
class Activation:
    """A hidden activation in every form it runs in: module, torch function, numpy (``out=``:
    into a buffer), and numpy derivative from (pre-activation z, activation h) for a
    hand-written backward (relu's and relu6's as a boolean mask: a product casts it to 0 / 1,
    and skipping the cast saves the hot loop a numpy call)."""

    module: type[nn.Module]
    torch: Callable[[Tensor], Tensor]
    numpy: Callable[[np.ndarray], np.ndarray]
    derivative: Callable[[np.ndarray, np.ndarray], np.ndarray]


#: 0-d float32 constants for the numpy forms: a Python float in a ufunc costs ~0.2–0.5 µs a call
#: more (its promotion) than a 0-d array, on arrays whose arithmetic takes less than that.
ZERO, ONE, SIX = (np.full((), v, np.float32) for v in (0.0, 1.0, 6.0))


def _relu6(z, out=None):
    out = np.maximum(z, ZERO, out=out)
    return np.minimum(out, SIX, out=out)  # np.clip costs more than the two


ACTIVATIONS: dict[str, Activation] = {
    "relu": Activation(nn.ReLU, torch.relu, lambda z, out=None: np.maximum(z, ZERO, out=out),
                       lambda z, h: z > ZERO),
    "relu6": Activation(nn.ReLU6, F.relu6, _relu6, lambda z, h: (z > ZERO) & (z < SIX)),
    "tanh": Activation(nn.Tanh, torch.tanh, lambda z, out=None: np.tanh(z, out=out),
                       lambda z, h: 1.0 - h * h),
}


def gaussian_head(mean: Tensor, std: Tensor, std_max: float = 0.0,
                  std_min: float = 0.0) -> tuple[Tensor, Tensor]:
    """(μ, σ) from the Gaussian's two linear heads: tanh, and softplus + ``std_min`` (MIN_STD
    when it is 0), bounded smoothly by ``std_max`` when it is set (:func:`bound_std`)."""
    sigma = F.softplus(std) + (std_min or MIN_STD)
    return torch.tanh(mean), (bound_std(sigma, std_max) if std_max else sigma)


def bound_std(sigma, std_max: float):
    """σ·M/(σ + M): σ itself while σ ≪ M, never above M (``--std-max``; tensors or arrays).

    Actions are clipped into [-1, 1], so a σ far above 1 samples ±1 whatever its value and the
    policy gradient barely acts on it; on reacher π's σ grew into the hundreds (docs/TRANSFER.md,
    findings 23 and 29). The bound keeps σ where the gradient reaches it.
    """
    return sigma * std_max / (sigma + std_max)


def numpy_std(std: np.ndarray, std_max: float = 0.0, std_min: float = 0.0) -> np.ndarray:
    """:func:`gaussian_head`'s σ in numpy."""
    sigma = np.logaddexp(0.0, std) + (std_min or MIN_STD)  # softplus
    return bound_std(sigma, std_max) if std_max else sigma


def sigmoid(x: np.ndarray) -> np.ndarray:
    """β's output function in numpy (torch.sigmoid)."""
    return 1.0 / (1.0 + np.exp(-x))


def _view(layer: nn.Linear) -> tuple[np.ndarray, np.ndarray]:
    return layer.weight.detach().numpy().T, layer.bias.detach().numpy()


class NumpyForward:
    """A network's linear layers as numpy views: its one numpy forward, and that forward's backward.

    torch's per-call overhead (~30 µs) dwarfs a 64-unit MLP; numpy on the same memory costs a
    quarter of that. The arrays alias the parameters, so in-place updates (``copy_parameters_``,
    ``ParameterStore.pull_into``, the option learner's numpy Adam) show through without
    rebuilding anything. ``heads`` maps each head's name to its layer and the function of its
    output (None: linear).
    """

    def __init__(self, linears: list[nn.Linear], activation: str,
                 heads: dict[str, tuple[nn.Linear, Callable | None]]):
        self.layers = [_view(layer) for layer in linears]
        self.heads = {name: (*_view(layer), out) for name, (layer, out) in heads.items()}
        self.activation = ACTIVATIONS[activation].numpy
        self.derivative = ACTIVATIONS[activation].derivative

    def __call__(self, obs: np.ndarray, heads: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
        """Each head's output (those in ``heads``, or all) for one observation or a batch."""
        h = np.asarray(obs, dtype=np.float32)
        for w, b in self.layers:
            h = self.activation(h @ w + b)
        return self.outputs(h, heads)

    def outputs(self, h: np.ndarray, heads: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
        """The heads on the last hidden layer ``h``."""
        out = {}
        for name in heads or self.heads:
            w, b, fn = self.heads[name]
            z = h @ w + b
            out[name] = z if fn is None else fn(z)
        return out

    def trace(self, x: np.ndarray) -> tuple[list, list, np.ndarray]:
        """The hidden layers with what :meth:`backward` needs: (each layer's input, its
        pre-activation, the last hidden layer)."""
        inputs, zs, h = [], [], np.asarray(x, dtype=np.float32)
        for w, b in self.layers:
            inputs.append(h)
            z = h @ w + b
            zs.append(z)
            h = self.activation(z)
        return inputs, zs, h

    def backward(self, inputs: list, zs: list, h: np.ndarray, head: str,
                 d_out: np.ndarray) -> list[np.ndarray]:
        """Gradients [W_1, b_1, …, W_head, b_head] from d loss / d (``head``'s linear output)."""
        grads = [d_out.T @ h, d_out.sum(0)]
        dh = d_out @ self.heads[head][0].T
        outputs = inputs[1:] + [h]
        for i in reversed(range(len(self.layers))):
            dz = dh * self.derivative(zs[i], outputs[i])
            grads[:0] = [dz.T @ inputs[i], dz.sum(0)]
            if i:
                dh = dz @ self.layers[i][0].T
        return grads


def _activation(name: str) -> type[nn.Module]:
    """Look up an activation by name (ReLU by default: the paper names none; the authors: relu6)."""
    try:
        return ACTIVATIONS[name].module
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
    return nn.Sequential(*body, nn.Linear(_width(in_dim, hidden), out_dim))


def _width(in_dim: int, hidden: tuple[int, ...]) -> int:
    return hidden[-1] if hidden else in_dim


def linears(layers: nn.Sequential) -> list[nn.Linear]:
    """The linear layers of a :func:`trunk`, in order."""
    return [m for m in layers if isinstance(m, nn.Linear)]


class Actor(nn.Module):
    """Policy π(a|s): softmax (Discrete) or state-dependent Gaussian (Box) head (appendix)."""

    def __init__(
        self,
        obs_dim: int,
        action_space: gymnasium.spaces.Discrete | gymnasium.spaces.Box,
        hidden: tuple[int, ...] = (64, 64),
        activation: str = "relu",
        std_max: float = 0.0,
        std_min: float = 0.0,
    ) -> None:
        super().__init__()
        self.std_max = float(std_max)  # the Gaussian's σ bound (0: none; gaussian_head)
        self.std_min = float(std_min)  # its floor (0: MIN_STD, the paper's)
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
        self._linears = linears(self.trunk)
        self._act_fn = ACTIVATIONS[activation].torch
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
        return gaussian_head(self.mean_head(h), self.std_head(h), self.std_max, self.std_min)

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
        mean, std = gaussian_head(F.linear(h, self.mean_head.weight, self.mean_head.bias),
                                  F.linear(h, self.std_head.weight, self.std_head.bias),
                                  self.std_max, self.std_min)
        noise = torch.randn(mean.shape, generator=generator)
        return (mean + std * noise).numpy()

    def numpy_sampler(self):
        """``act`` in numpy: a function ``(obs, rng: np.random.Generator) -> action`` (fast path).

        Same distribution as ``forward`` (tested); it reads this actor's parameters live.
        """
        if self.discrete:
            f = NumpyForward(self._linears, self.activation, {"logits": (self.logits_head, None)})

            def sample(obs, rng):
                z = f(obs)["logits"]
                c = np.cumsum(np.exp(z - z.max()))
                return int(np.searchsorted(c, rng.random() * c[-1], side="right"))
        else:
            std_max, std_min = self.std_max, self.std_min
            std = (lambda z: numpy_std(z, std_max, std_min)) if std_max or std_min else numpy_std
            f = NumpyForward(self._linears, self.activation,
                             {"mean": (self.mean_head, np.tanh), "std": (self.std_head, std)})

            def sample(obs, rng):
                out = f(obs)
                mean, std = out["mean"], out["std"]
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

    def numpy_view(self) -> NumpyForward:
        """This network in numpy on its own memory: heads ``q`` (tanh with ``q_tanh``) and ``beta``."""
        return NumpyForward(linears(self.trunk), self.activation,
                            {"q": (self.q_head, np.tanh if self.q_tanh else None),
                             "beta": (self.beta_head, sigmoid)})

    def numpy_forward(self):
        """A function ``obs -> (q [n], beta [n])`` in numpy for one observation (fast path)."""
        f = self.numpy_view()

        def q_beta(obs):
            out = f(obs)
            return out["q"], out["beta"]
        return q_beta

    def forward(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """(q [B, n] linear (or tanh), beta [B, n] sigmoid) for a batch of observations."""
        h = self.trunk(obs)
        q = self.q_head(h)
        return (torch.tanh(q) if self.q_tanh else q), torch.sigmoid(self.beta_head(h))


def build_models(config, observation_space, action_space) -> tuple[Actor, Critic]:
    """The run's actor and critic (``hidden_layers`` × ``hidden``, ``activation``)."""
    hidden = (config.hidden,) * config.hidden_layers
    n = int(math.prod(observation_space.shape))
    return (Actor(n, action_space, hidden=hidden, activation=config.activation,
                  std_max=config.std_max, std_min=config.std_min),
            Critic(n, hidden=hidden, activation=config.activation))


def build_option_network(config, obs_dim: int, n_options: int) -> OptionNetwork:
    """The run's option network (``option_layers`` × ``option_hidden``): every site builds it here."""
    return OptionNetwork(obs_dim, n_options, hidden=(config.option_hidden,) * config.option_layers,
                         activation=config.activation, q_tanh=config.option_q_tanh)
