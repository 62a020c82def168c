"""`UniOMA`: the trainer's whole structural term as one torch module.

Per batch, as `unioma train` does with `structure.prefetch = false`:

1. the input kernels `K_x^m` of the batch (RBF with the median heuristic on the given
   features, the unit-diagonal Gram matrix of TCK posterior features, or a given kernel);
2. stage 1, the consensus `C*`: the GW barycenter of the `K_x^m` weighted by lambda (solved in
   Rust from the pairing of samples, GIL released), or at couplings held at the pairing,
   `C* = sum_m lambda_m K_x^m`;
3. each embedding kernel `K_z^m` (unit rows, RBF with the capped median heuristic) and
   `d_m = GW(C*, K_z^m)` at a coupling held at the pairing of samples, or solved in Rust and
   held fixed for the gradient: for CPU embeddings in one Rust call with the gradients in
   closed form (one node of the graph), on other devices as torch expressions there;
4. `loss = L_c + alpha_eff * (sum_m lambda_m d_m + tau sum_m lambda_m ln lambda_m)` with
   `lambda = softmax(w)`; `alpha_eff` is `alpha` (`alpha_scale = "absolute"`) or fixed on the
   first training step at `alpha L_c / sum_m lambda_m d_m` (`"relative"`).

`w` is a buffer, not a parameter: the user's optimiser never sees it. Its update is Algorithm
1's plain gradient step, taken when the loss's backward pass reaches `w`:
`w -= lambda_lr / alpha_eff * dloss/dw` (per unit alpha, so lambda moves at the same speed
whatever alpha is). So call `backward()` once per `forward()` in training mode; a loss that
is scaled (gradient accumulation) scales lambda's step alike.
"""

from __future__ import annotations

import collections.abc
import math
from typing import Any, Dict, List, NamedTuple, Optional, Sequence, Tuple, Union

import numpy as np
import torch

from .. import _unioma
from .._arrays import count, finite, real
from . import distributed
from .structure import embedding_kernel, fixed_coupling_gw, solve_coupling

__all__ = ["UniOMA", "UniOMAOutput", "INPUT_KERNELS"]

#: How a modality's entry of `inputs` becomes its input kernel.
INPUT_KERNELS = ("rbf", "tck", "precomputed")

_CHOICES = {
    "alpha_scale": ("relative", "absolute"),
    "couplings": ("pairing", "solved"),
    "coupling_start": ("pairing", "product"),
    "barycenter_couplings": ("solved", "pairing"),
    "embedding_kernel": ("rbf", "cosine"),
}


class UniOMAOutput(NamedTuple):
    """What `UniOMA.forward` returns."""

    #: `L_c + alpha_eff * structural`, in the graph.
    loss: torch.Tensor
    #: `sum_m lambda_m d_m (+ tau sum_m lambda_m ln lambda_m)`, per unit alpha, in the graph.
    structural: torch.Tensor
    #: `d_m` per modality (detached, float64, CPU).
    gw: torch.Tensor
    #: lambda used in this step (float64, CPU).
    weights: torch.Tensor
    #: The alpha the term is weighed with.
    alpha_eff: float
    #: The consensus `C*` of the (global) batch (float64, CPU).
    cstar: torch.Tensor
    #: The couplings held for the term (float64, CPU), one per modality (at the pairing of
    #: samples, `I / N`, each built when read).
    plans: Sequence[torch.Tensor]


class _HostStructural(torch.autograd.Function):
    """`sum_m lambda_m d_m (+ tau sum_m lambda_m ln lambda_m)` of CPU embeddings as one node
    of the graph: every `d_m` in one Rust call (`K_z`, the value and `∂d_m/∂z_m` in closed
    form, couplings held, as the trainer's `host_term`), lambda and its entropy on the host.
    The same term as the torch expressions, without their `N x N` operations forward and back
    and a dozen small nodes. Inputs: `w` (the logits, a leaf whose gradient steps lambda), the
    consensus, the options, a dict that receives the values and plans, then the embeddings."""

    @staticmethod
    def forward(ctx, w, cstar, spec, sink, *zs):  # type: ignore[override]
        names, kernel, gamma_max, couplings, start, max_iter, lam, log_lam, tau = spec
        arrays = [
            z.detach().numpy() if z.dtype in (torch.float32, torch.float64) else z.detach().double().numpy()
            for z in zs
        ]
        # Gradients come back in each input's dtype (float32 stays float32).
        values, grads, plans = _unioma.embedding_gw_terms(
            cstar, arrays, names, kernel, gamma_max, couplings, start, max_iter
        )
        # A few floats: plain Python is cheaper here than any array call.
        total = sum(l * d for l, d in zip(lam, values))
        # dS/dlambda: d, plus the entropy's tau (ln lambda + 1) (the 1 cancels in softmax's
        # Jacobian).
        slope = list(values)
        if log_lam is not None and tau > 0:
            total += tau * sum(l * ll for l, ll in zip(lam, log_lam))
            slope = [s + tau * ll for s, ll in zip(slope, log_lam)]
        ctx.lam, ctx.slope, ctx.learn, ctx.w_device = lam, slope, log_lam is not None, w.device
        ctx.grads = [
            g if g.dtype == z.dtype else g.to(z.dtype) for g, z in zip(map(torch.from_numpy, grads), zs)
        ]
        sink["values"], sink["plans"] = values, plans
        return torch.tensor(total, dtype=zs[0].dtype)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad):  # type: ignore[override]
        g = float(grad)
        lam = ctx.lam
        grad_w = None
        if ctx.learn and ctx.needs_input_grad[0]:
            # Softmax's Jacobian: dS/dw_k = lambda_k (s_k - sum_j lambda_j s_j).
            mean = sum(l * s for l, s in zip(lam, ctx.slope))
            step = [g * l * (s - mean) for l, s in zip(lam, ctx.slope)]
            grad_w = torch.tensor(step, dtype=torch.float64, device=ctx.w_device)
        return (grad_w, None, None, None, *[(g * l) * gz for l, gz in zip(lam, ctx.grads)])


def _log_softmax(logits: List[float]) -> Tuple[List[float], List[float]]:
    """`(softmax, log_softmax)` of a few logits, as Python floats."""
    top = max(logits)
    shifted = [v - top for v in logits]
    norm = math.log(sum(math.exp(v) for v in shifted))
    log_lam = [v - norm for v in shifted]
    return [math.exp(v) for v in log_lam], log_lam


class _PairingPlans(collections.abc.Sequence):
    """The couplings at the pairing of samples, `I / N` per modality, built when read."""

    def __init__(self, n: int, count: int) -> None:
        self._n, self._count = n, count

    def __len__(self) -> int:
        return self._count

    def __getitem__(self, i):  # type: ignore[override]
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(self._count))]
        if not -self._count <= i < self._count:
            raise IndexError(f"plan {i} of {self._count}")
        return torch.eye(self._n, dtype=torch.float64) / self._n

    def __repr__(self) -> str:
        return f"[I / {self._n}] * {self._count}"


def _arrays(inputs: Sequence[Any]) -> List[Any]:
    """Tensors and arrays as they are, anything else (nested lists) as a float64 array."""
    return [x if isinstance(x, (torch.Tensor, np.ndarray)) else np.asarray(x, dtype=np.float64) for x in inputs]


def _choice(key: str, value: Any) -> str:
    if value not in _CHOICES[key]:
        expected = " or ".join(f"'{c}'" for c in _CHOICES[key])
        raise ValueError(f"unknown {key} '{value}' (expected {expected})")
    return value


class UniOMA(torch.nn.Module):
    """The UniOMA structural term, with the trainer's keys and defaults (`docs/config.md`).

    Args:
        modalities: the modality names, in the order of `forward`'s lists.
        input_kernels: per modality (a list in that order, or a dict by name) how its entry of
            `inputs` becomes `K_x`: `"rbf"` (RBF, median heuristic, on features as given:
            standardise them first, as `unioma.data` does), `"tck"` (unit-diagonal `F Fᵀ` of
            TCK posterior features, `unioma.kernels.Tck.features`) or `"precomputed"` (an
            `N x N` kernel of the global batch). Default: `"rbf"` for all.
        alpha, alpha_scale: `objective.alpha` (0.1) and `objective.alpha_scale` (`relative`).
        couplings: `structure.couplings`, `"pairing"` (default) or `"solved"`;
            `coupling_start` is where solved couplings start (`"pairing"` or `"product"`).
        barycenter_couplings, barycenter_iters: `structure.barycenter_couplings` (`solved`)
            and `structure.barycenter_iters` (5).
        gw_max_iter: `structure.gw_max_iter` (1000), the cap of every GW solve.
        learn_lambda, lambda_lr, lambda_temperature: `objective.learn_lambda` (True),
            `objective.lambda_lr` (10) and `objective.lambda_temperature` (0.05).
        embedding_kernel, embedding_gamma_max: `structure.embedding_kernel` (`rbf`) and
            `structure.embedding_gamma_max` (16).
        threads: rayon threads of the barycenter (None: every core).
        process_group: the `torch.distributed` group to gather the batch over (default: the
            whole world when initialised).

    >>> term = UniOMA(["vision", "force"], input_kernels=["rbf", "tck"])
    >>> out = term([x_vision, f_force], [z_vision, z_force], contrastive)
    >>> out.loss.backward()          # encoders' gradients; lambda steps here
    >>> term.modality_weights()      # {'vision': 0.6, 'force': 0.4}
    """

    def __init__(
        self,
        modalities: Sequence[str],
        input_kernels: Union[None, Sequence[str], Dict[str, str]] = None,
        alpha: float = 0.1,
        alpha_scale: str = "relative",
        couplings: str = "pairing",
        coupling_start: str = "pairing",
        barycenter_couplings: str = "solved",
        barycenter_iters: int = 5,
        gw_max_iter: int = 1000,
        learn_lambda: bool = True,
        lambda_lr: float = 10.0,
        lambda_temperature: float = 0.05,
        embedding_kernel: str = "rbf",
        embedding_gamma_max: float = 16.0,
        threads: Optional[int] = None,
        process_group: Any = None,
    ) -> None:
        super().__init__()
        names = [str(m) for m in modalities]
        if not names:
            raise ValueError("modalities is empty")
        if len(set(names)) != len(names):
            raise ValueError(f"modalities has repeated names: {names}")
        self.modalities = names
        if input_kernels is None:
            kinds = ["rbf"] * len(names)
        elif isinstance(input_kernels, dict):
            unknown = sorted(set(input_kernels) - set(names))
            if unknown:
                raise ValueError(f"input_kernels names unknown modalities {unknown} (modalities: {names})")
            kinds = [input_kernels.get(m, "rbf") for m in names]
        else:
            kinds = list(input_kernels)
            if len(kinds) != len(names):
                raise ValueError(f"input_kernels has {len(kinds)} entries for {len(names)} modalities")
        for m, k in zip(names, kinds):
            if k not in INPUT_KERNELS:
                raise ValueError(f"unknown input kernel '{k}' of modality '{m}' (expected one of {INPUT_KERNELS})")
        self.input_kernels = kinds
        self.alpha = finite(alpha, "alpha", minimum=0.0)
        self.alpha_scale = _choice("alpha_scale", alpha_scale)
        self.couplings = _choice("couplings", couplings)
        self.coupling_start = _choice("coupling_start", coupling_start)
        self.barycenter_couplings = _choice("barycenter_couplings", barycenter_couplings)
        self.barycenter_iters = count(barycenter_iters, "barycenter_iters")
        self.gw_max_iter = count(gw_max_iter, "gw_max_iter")
        self.learn_lambda = bool(learn_lambda)
        self.lambda_lr = finite(lambda_lr, "lambda_lr", minimum=0.0)
        self.lambda_temperature = finite(lambda_temperature, "lambda_temperature", minimum=0.0)
        self.embedding_kernel = _choice("embedding_kernel", embedding_kernel)
        self.embedding_gamma_max = finite(embedding_gamma_max, "embedding_gamma_max", positive=True)
        self.threads = None if threads is None else count(threads, "threads")
        self.process_group = process_group
        # The modality weights' logits and the relative alpha (NaN until the first step fixes
        # it): buffers, so state_dict carries them and no optimiser touches them.
        self.register_buffer("w", torch.zeros(len(names), dtype=torch.float64))
        self.register_buffer("alpha_eff", torch.tensor(float("nan"), dtype=torch.float64))
        #: The gradient of the last backward pass with respect to `w` (float64, CPU).
        self.last_w_grad: Optional[torch.Tensor] = None
        self._pending: Optional[tuple] = None
        #: Stage 2 of CPU embeddings in one Rust call per step (`False`: as torch expressions,
        #: as for embeddings on another device; the two agree to round-off).
        self.host_terms = True

    # -- lambda -----------------------------------------------------------------------------

    def _lambda_of(self, w: torch.Tensor) -> torch.Tensor:
        if self.learn_lambda:
            return torch.softmax(w, dim=0)
        return torch.full_like(w, 1.0 / w.numel())

    def modality_weights(self) -> Dict[str, float]:
        """lambda by modality name: the learned sensor importance."""
        lam = self._lambda_of(self.w.detach().cpu())
        return {m: float(v) for m, v in zip(self.modalities, lam)}

    def extra_repr(self) -> str:
        return (
            f"modalities={self.modalities}, alpha={self.alpha} ({self.alpha_scale}), "
            f"couplings={self.couplings}, barycenter_couplings={self.barycenter_couplings}"
        )

    # -- inputs -----------------------------------------------------------------------------

    def _input_rows(self, inputs: Sequence[Any]) -> Dict[str, int]:
        """Checks one 2-d entry per modality; the rows of each that is not a precomputed
        kernel, by modality."""
        m = len(self.modalities)
        if len(inputs) != m:
            raise ValueError(
                f"inputs has {len(inputs)} entries but the module was built for {m} modalities {self.modalities}"
            )
        rows = {}
        for name, kind, x in zip(self.modalities, self.input_kernels, inputs):
            shape = tuple(x.shape) if hasattr(x, "shape") else None
            if shape is None or len(shape) != 2:
                raise ValueError(f"inputs of '{name}' must be a 2-d array or tensor, got {shape}")
            if kind != "precomputed":
                rows[name] = shape[0]
        return rows

    def _check_lists(self, inputs: Sequence[Any], embeddings: Sequence[Any]) -> None:
        input_rows = self._input_rows(inputs)
        m = len(self.modalities)
        if len(embeddings) != m:
            raise ValueError(
                f"embeddings has {len(embeddings)} entries but the module was built for {m} modalities {self.modalities}"
            )
        for name, z in zip(self.modalities, embeddings):
            if not isinstance(z, torch.Tensor) or z.dim() != 2 or not z.is_floating_point():
                what = tuple(z.shape) if isinstance(z, torch.Tensor) else type(z).__name__
                raise ValueError(f"embeddings of '{name}' must be a float (N, d) tensor, got {what}")
        rows = {name: z.shape[0] for name, z in zip(self.modalities, embeddings)}
        if len(set(rows.values())) != 1:
            raise ValueError(f"the modalities' embeddings have different batch sizes {rows}")
        n = next(iter(rows.values()))
        if n < 2:
            raise ValueError(f"a batch needs at least 2 samples, got {n}")
        for name, r in input_rows.items():
            if r != n:
                raise ValueError(f"inputs of '{name}' has {r} rows for a batch of {n} embeddings")

    @staticmethod
    def _host(x: Any, name: str = "inputs") -> np.ndarray:
        """`x` as a host array for the Rust call: float32 and float64 CPU tensors and arrays as
        they are (no copy; the call converts float32), other real types as float64."""
        if isinstance(x, torch.Tensor):
            if x.device.type == "cpu" and x.dtype in (torch.float32, torch.float64):
                return x.detach().numpy()
            if x.is_complex():
                raise TypeError(f"{name} must be real, got a {x.dtype} tensor")
            return x.detach().to("cpu", torch.float64).numpy()
        a = np.asarray(x)
        if a.dtype in (np.float32, np.float64):
            return a
        if a.dtype.kind not in "fiub":
            raise TypeError(f"{name} must be a real float or integer array, got dtype {a.dtype}")
        return a.astype(np.float64)

    def __getstate__(self) -> Dict[str, Any]:
        # A background stage 1 does not copy or pickle; the copy computes its own.
        state = self.__dict__.copy()
        state["_pending"] = None
        return state

    # -- stage 1 ----------------------------------------------------------------------------

    def _agree(self, shapes: List[int]) -> None:
        agreed = distributed.gather_ints(shapes, self.process_group)
        if any(a != agreed[0] for a in agreed):
            raise ValueError(
                "the ranks' inputs or embeddings have different shapes "
                f"(per rank: {agreed}); every rank must hold the same number of samples"
            )

    def _host_inputs(self, inputs: Sequence[Any], device: Any) -> List[np.ndarray]:
        """Each modality's inputs of the global batch as host arrays (gathered from every
        rank under `torch.distributed`; a precomputed kernel is already global)."""
        size, _ = distributed.world(self.process_group)
        out = []
        for name, kind, x in zip(self.modalities, self.input_kernels, inputs):
            what = f"inputs of '{name}'"
            if size > 1 and kind != "precomputed":
                t = torch.as_tensor(self._host(x, what), device=device)
                x = distributed.all_gather(t, self.process_group)
            out.append(self._host(x, what))
        return out

    def _lambda_list(self) -> Tuple[List[float], Optional[List[float]]]:
        """lambda and its logarithm (`None` when lambda is not learned) as Python floats."""
        if self.learn_lambda:
            return _log_softmax(self.w.tolist())
        m = len(self.modalities)
        return [1.0 / m] * m, None

    def _stage1_args(self, hosts: List[np.ndarray], n: int, lam: Sequence[float]) -> tuple:
        solved = self.barycenter_couplings == "solved"
        weights = [float(v) for v in lam]
        if solved:
            total = sum(weights)
            weights = [v / total for v in weights]
        return (
            hosts, self.input_kernels, self.modalities, n, weights, solved,
            self.barycenter_iters, self.gw_max_iter, self.threads,
        )

    def _stage1(self, hosts: List[np.ndarray], n: int, lam: Sequence[float]) -> np.ndarray:
        """The input kernels of the global batch and their consensus `C*` at weights `lam`:
        one Rust call, without the GIL (so a prefetch beside the step holds it at no point)."""
        return _unioma.input_consensus(*self._stage1_args(hosts, n, lam))

    def prefetch(self, inputs: Sequence[Any]) -> None:
        """Starts stage 1 (input kernels and `C*`) of the batch `inputs` on a background thread,
        at the current lambda; the next `forward` with these same input objects uses it. Call it
        with the next batch before this step's `backward()`: the barycenter then runs beside the
        backward pass and the optimiser, as the trainer's default `structure.prefetch = true`
        does, and `C*` uses lambda one step old. The inputs are copied first (they may change
        at once), and the background work, a Rust thread, never takes the GIL: it holds up
        nothing of the step (the next `forward` waits only if it has not finished)."""
        given, inputs = inputs, _arrays(inputs)
        rows = set(self._input_rows(inputs).values())
        if len(rows) > 1:
            raise ValueError(f"the modalities' inputs have different batch sizes {sorted(rows)}")
        size, _ = distributed.world(self.process_group)
        if size > 1:
            self._agree([v for x in inputs for v in x.shape])
        device = next((x.device for x in inputs if isinstance(x, torch.Tensor)), None)
        hosts = self._host_inputs(inputs, device or distributed.collective_device(self.process_group))
        n = next(iter(rows)) * size if rows else hosts[0].shape[0]
        args = self._stage1_args(hosts, n, self._lambda_list()[0])
        self._pending = (list(given), _unioma.input_consensus_start(*args))

    # -- the term ---------------------------------------------------------------------------

    def forward(
        self,
        inputs: Sequence[Any],
        embeddings: Sequence[torch.Tensor],
        contrastive_loss: Union[torch.Tensor, float],
    ) -> UniOMAOutput:
        """The loss of one batch and its parts.

        Args:
            inputs: per modality, the batch's input features (`(B, F)`: tensors or arrays) or,
                for `"precomputed"`, its `N x N` input kernel of the global batch.
            embeddings: per modality, the encoder's `(B, d)` output (not normalised: the module
                normalises rows, in the graph).
            contrastive_loss: `L_c` of the batch (a scalar tensor in the graph, or a number).

        Under `torch.distributed`, `inputs` and `embeddings` are this rank's shard: they are
        gathered (gradients flow back to the shard), so every rank computes the same term of
        the global batch; a relative alpha is fixed from the ranks' mean `L_c`.
        """
        given, inputs = inputs, _arrays(inputs)
        self._check_lists(inputs, embeddings)
        group = self.process_group
        size, _ = distributed.world(group)
        if size > 1:
            self._agree([v for z in embeddings for v in z.shape] + [v for x in inputs for v in x.shape])
            embeddings = [distributed.all_gather(z, group) for z in embeddings]
        # On the CPU the Rust call of stage 2 checks the values (one pass fewer).
        on_host = self.host_terms and all(z.device.type == "cpu" for z in embeddings)
        if not on_host:
            for name, z in zip(self.modalities, embeddings):
                if not bool(torch.isfinite(z.detach()).all()):
                    raise ValueError(f"embeddings of '{name}' hold NaN or infinite values")
        lc = contrastive_loss
        lc_value = float(lc.detach()) if isinstance(lc, torch.Tensor) else real(lc, "contrastive_loss")
        if not math.isfinite(lc_value):
            raise ValueError(f"contrastive_loss is not finite ({lc_value})")
        n = embeddings[0].shape[0]

        # lambda, in the graph of a copy of w whose gradient steps w.
        learning = self.training and self.learn_lambda and torch.is_grad_enabled()
        w_leaf = self.w.detach().clone().requires_grad_(learning)
        if on_host:
            lam, log_lam = self._lambda_list()
            lam_values = torch.tensor(lam, dtype=torch.float64)
        else:
            lam_values = self._lambda_of(self.w.detach()).cpu()

        # Stage 1: prefetched for these inputs, or computed here.
        pending, self._pending = self._pending, None
        if pending is not None and len(pending[0]) == len(given) and all(a is b for a, b in zip(pending[0], given)):
            cstar = pending[1].result()
        else:
            cstar = self._stage1(self._host_inputs(inputs, embeddings[0].device), n, lam_values.tolist())

        # Stage 2.
        if on_host:
            sink: Dict[str, Any] = {}
            tau = self.lambda_temperature if self.learn_lambda else 0.0
            spec = (
                self.modalities, self.embedding_kernel, self.embedding_gamma_max,
                self.couplings, self.coupling_start, self.gw_max_iter, lam, log_lam, tau,
            )
            structural = _HostStructural.apply(w_leaf, np.asarray(cstar, dtype=np.float64), spec, sink, *embeddings)
            if sink["plans"] is None:
                plans: Sequence[torch.Tensor] = _PairingPlans(n, len(embeddings))
            else:
                plans = [torch.from_numpy(p) for p in sink["plans"]]
            d_values = torch.tensor(sink["values"], dtype=torch.float64)
            weighted = sum(l * d for l, d in zip(lam, sink["values"]))
        else:
            d, plans = self._graph_terms(cstar, embeddings, n)
            d_values = d.detach().to("cpu", torch.float64)
            dtype, device = embeddings[0].dtype, embeddings[0].device
            structural = (self._lambda_of(w_leaf).to(device=device, dtype=dtype) * d).sum()
            if self.learn_lambda and self.lambda_temperature > 0:
                neg_entropy = (torch.softmax(w_leaf, 0) * torch.log_softmax(w_leaf, 0)).sum()
                structural = structural + self.lambda_temperature * neg_entropy.to(device=device, dtype=dtype)
            weighted = float((lam_values * d_values).sum())

        alpha_eff, first = self._alpha_for(lc_value, weighted, size, group)
        total = alpha_eff * weighted + lc_value
        if not (math.isfinite(total) and abs(total) <= torch.finfo(embeddings[0].dtype).max):
            raise ValueError(
                f"the loss is not finite in {embeddings[0].dtype}: contrastive {lc_value} + "
                f"alpha {alpha_eff} x GW term {weighted}"
            )
        # The first training step fixes the relative alpha (once the loss is known to be good).
        if first and self.training:
            self.alpha_eff.fill_(alpha_eff)
        loss = structural * alpha_eff
        loss = loss + (lc if isinstance(lc, torch.Tensor) else lc_value)
        if learning and alpha_eff > 0:
            w_leaf.register_hook(self._lambda_step(alpha_eff))
        return UniOMAOutput(
            loss=loss,
            structural=structural,
            gw=d_values,
            weights=lam_values,
            alpha_eff=alpha_eff,
            cstar=torch.as_tensor(np.asarray(cstar, dtype=np.float64)),
            plans=plans,
        )

    def _graph_terms(self, cstar: Any, embeddings: Sequence[torch.Tensor], n: int):
        """`d_m` as torch expressions of `K_z^m` on the embeddings' device (a GPU's, say)."""
        ds, plans = [], []
        for z in embeddings:
            k = embedding_kernel(z, self.embedding_kernel, self.embedding_gamma_max)
            c = torch.as_tensor(cstar, device=z.device, dtype=k.dtype)
            if self.couplings == "pairing":
                # At T = I / N the square loss is the mean squared entrywise difference.
                ds.append((c - k).square().mean())
                plans.append(torch.eye(n, dtype=torch.float64) / n)
            else:
                g0 = np.eye(n) / n if self.coupling_start == "pairing" else None
                plan = solve_coupling(c, k, self.gw_max_iter, g0)
                t = torch.as_tensor(plan, device=z.device, dtype=k.dtype)
                ds.append(fixed_coupling_gw(c, k, t))
                plans.append(torch.from_numpy(plan))
        dtype = embeddings[0].dtype
        return torch.stack([x.to(dtype) for x in ds]), plans

    def _alpha_for(self, lc: float, weighted: float, size: int, group: Any) -> Tuple[float, bool]:
        """The alpha the term is weighed with, and whether it is the relative alpha computed
        now (the first step's, which the caller stores)."""
        if self.alpha_scale == "absolute":
            return self.alpha, False
        a = float(self.alpha_eff)
        if math.isfinite(a):
            return a, False
        if size > 1:
            t = torch.tensor([lc], dtype=torch.float64, device=distributed.collective_device(group))
            torch.distributed.all_reduce(t, group=group)
            lc = float(t) / size
        if not (math.isfinite(weighted) and weighted > 0):
            raise ValueError(
                "alpha_scale='relative' needs a positive GW term on the first step to scale by, "
                f"got {weighted} (contrastive {lc})"
            )
        a = self.alpha * lc / weighted
        if not math.isfinite(a):
            raise ValueError(
                f"the relative alpha is not finite: alpha {self.alpha} x contrastive {lc} / "
                f"GW term {weighted} = {a}; rescale the contrastive loss or use alpha_scale='absolute'"
            )
        return a, True

    def _lambda_step(self, alpha_eff: float):
        def step(grad: torch.Tensor) -> None:
            g = grad.detach().to("cpu", torch.float64)
            self.last_w_grad = g
            with torch.no_grad():
                self.w.sub_((self.lambda_lr / alpha_eff) * g.to(self.w.device))

        return step
