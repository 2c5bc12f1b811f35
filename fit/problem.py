"""The problem of a fit: shared physical parameters and per-drop nuisance parameters, and
how the drops' data are laid out for the jit-compiled residuals (:mod:`fit.residuals`).

The internal vector ``x`` (n_x,) holds the P physical coordinates
(:class:`fit.parameters.ParameterSpec`), then each drop's free nuisance entries in
:data:`fit.parameters.NUISANCE_NAMES` order. Drops whose systems share a structure form a
group: one padded stack of samples and weights, one ``lax.map`` in the residuals.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from paradyn_jax.cache import cacheable_errors
from paradyn_jax.compiled import jit
from paradyn_jax.solver_config import FIT, SolverConfig

from .errors import FitError
from .parameters import (DYNAMIC, NUISANCE_SIZE, TIME_OFFSET, ParameterSpec, apply_physical,
                         initial_state_from_nuisance, nominal_value, physical_to_internal)
from .prepare import PreparedDrop, prepare_drop
from .residuals import Layout, evaluate, group_residuals
from .signals import KNOWN_SIGNALS, columns_of


@functools.cache
def _physical_jacobian():
    """``d(physical values)/d(internal coordinates)`` of :func:`fit.parameters.apply_physical`
    as one program (the specifications static): ``(system, specs, xi) -> (P, P)``."""
    import jax
    import jax.numpy as jnp

    def jacobian(system, specs, xi):
        def values(xi):
            _, vals = apply_physical(system, specs, xi)
            return jnp.stack([vals[s.name] for s in specs])
        return jax.jacfwd(values)(xi)

    return jit(jacobian, static_argnums=1)


@dataclass
class _Group:
    """Drops that share a system structure (one ``lax.map`` in the residuals)."""

    members: list           # indices into Problem.drops
    names: tuple            # union of the fitted signals
    n_max: int              # padded sample count
    rows: int               # residuals per drop (padded layout)
    data: dict              # stacked arrays (jax-ready NumPy)
    systems: Any            # stacked System pytree
    gather: np.ndarray      # (K, P + NUISANCE_SIZE) index into x_ext, or -1 (fixed entry)
    basis_dyn: np.ndarray   # (K, P + NUISANCE_SIZE, Ld) one-hot: physical, dynamic nuisance
    basis_out: np.ndarray   # (K, P + NUISANCE_SIZE, Ls) one-hot: prediction-only nuisance
    columns: np.ndarray     # (K, Ld + Ls) global column of each local one (n_x: padding)
    shift: bool             # some drop fits the inertial time offset


class Problem:
    """The fit of shared physical parameters and per-drop nuisance parameters.

    Args:
        drops: :class:`fit.droptest.DropTest` objects or paths (or :class:`PreparedDrop`).
        free: names of the shared physical parameters (``paradyn_jax.replace`` names).
        guess: name -> first guess (default: the first drop's configuration).
        signals, sigma, wind, refine_initial, gyro_bias, accel_bias, time_offset: see
            :func:`fit.prepare.prepare_drop`.
        config: the :class:`paradyn_jax.SolverConfig` of the simulations (default
            :data:`paradyn_jax.solver_config.FIT`; its adjoint is replaced by forward mode).
        labels: names of the drops in reports (default: file names or ``drop<k>``).

    Attributes:
        specs: the :class:`ParameterSpec` of each free name.
        drops: the :class:`PreparedDrop` list.
        x0: (n_x,) internal start: the P physical coordinates, then each drop's free nuisance
            entries in :data:`NUISANCE_NAMES` order.
        nuisance_columns: per drop, the global indices of its free nuisance entries.
        n_data: number of measured (finite) samples times columns, the length of the active
            residual vector over the full record.
    """

    def __init__(self, drops, free: Sequence[str] = ("mu11", "mu33"), *,
                 guess: Mapping[str, float] | None = None,
                 signals: Iterable[str] | None = None, sigma: Mapping[str, Any] | None = None,
                 wind: bool = False, refine_initial: bool = False, gyro_bias: bool = True,
                 accel_bias: bool = True, time_offset: bool = False,
                 config: SolverConfig = FIT, labels: Sequence[str] | None = None):
        import jax
        if not jax.config.jax_enable_x64:
            raise FitError("the fit computes in float64: call "
                           "jax.config.update('jax_enable_x64', True) first")
        drops = list(drops)
        if not drops:
            raise FitError("no drop to fit")
        if not isinstance(config, SolverConfig):
            raise FitError(f"config: must be a paradyn_jax.SolverConfig, got "
                           f"{type(config).__name__}")
        free = [f for f in free]
        if len(set(free)) != len(free):
            raise FitError(f"free: duplicate names in {', '.join(free)}")
        if not free:
            raise FitError("free: at least one physical parameter is needed")
        prepared = []
        seen = {}
        for k, d in enumerate(drops):
            if isinstance(d, PreparedDrop):
                prepared.append(d)
                continue
            lab = labels[k] if labels is not None else None
            p = prepare_drop(d, label=lab, signals=signals, sigma=sigma, wind=wind,
                             refine_initial=refine_initial, gyro_bias=gyro_bias,
                             accel_bias=accel_bias, time_offset=time_offset)
            if p.file is None and lab is None:
                p.label = f"drop{k + 1}"
            if p.label in seen:
                seen[p.label] += 1
                p.label = f"{p.label}#{seen[p.label]}"
            else:
                seen[p.label] = 1
            prepared.append(p)
        self.drops: list[PreparedDrop] = prepared
        base = prepared[0].system
        self.specs = [ParameterSpec.of(name, base) for name in free]
        self.names = list(free)
        self.nominal = {name: nominal_value(base, name) for name in free}
        self.guess = dict(self.nominal)
        for key, value in (guess or {}).items():
            if key not in free:
                raise FitError(f"guess {key!r}: not a free parameter ({', '.join(free)})")
            try:
                self.guess[key] = float(value)
            except (TypeError, ValueError):
                raise FitError(f"guess {key}: must be a number, got {value!r}") from None
        self.config = config
        P = len(self.specs)
        self.n_phys = P
        # Global layout: physical first, then each drop's free nuisance entries.
        cols, offset = [], P
        for p in prepared:
            n = int(p.free.sum())
            cols.append(np.arange(offset, offset + n))
            offset += n
        self.nuisance_columns = cols
        self.n_x = offset
        xi0 = physical_to_internal(base, self.specs, self.guess)
        self.x0 = np.concatenate([xi0] + [p.eta0[p.free] for p in prepared])
        self.n_data = sum(p.n_measured for p in prepared)
        self._build_groups()
        self._arrays_device = None
        self._device = None

    # -- layout ---------------------------------------------------------------------------
    def x_from(self, phys: Mapping[str, float] | None = None,
               etas: Sequence[np.ndarray] | None = None) -> np.ndarray:
        """An internal vector from physical values (missing: the guess) and per-drop nuisance
        vectors (:data:`NUISANCE_SIZE`,) (missing: the drops' start estimates)."""
        values = dict(self.guess)
        values.update(phys or {})
        parts = [physical_to_internal(self.drops[0].system, self.specs, values)]
        for k, p in enumerate(self.drops):
            eta = p.eta0 if etas is None or etas[k] is None else np.asarray(etas[k])
            parts.append(eta[p.free])
        return np.concatenate(parts)

    def nuisance(self, x: np.ndarray, k: int) -> np.ndarray:
        """Drop ``k``'s full nuisance vector (:data:`NUISANCE_SIZE`,) at the internal point
        ``x``."""
        p = self.drops[k]
        eta = p.eta0.copy()
        eta[p.free] = np.asarray(x)[self.nuisance_columns[k]]
        return eta

    def initial_state(self, x: np.ndarray, k: int) -> np.ndarray:
        """Drop ``k``'s (13,) initial state at the internal point ``x``."""
        import jax.numpy as jnp
        eta = self.nuisance(x, k)
        return np.asarray(initial_state_from_nuisance(jnp.asarray(eta),
                                                      jnp.asarray(self.drops[k].q_ref)))

    def physical(self, x: np.ndarray) -> dict:
        """name -> physical value at the internal point ``x``."""
        import jax.numpy as jnp
        _, vals = apply_physical(self.drops[0].system, self.specs,
                                 jnp.asarray(np.asarray(x)[:self.n_phys]))
        return {k: float(v) for k, v in vals.items()}

    def physical_jacobian(self, x: np.ndarray) -> np.ndarray:
        """``d(physical values)/d(internal physical coordinates)`` (P, P) at ``x``."""
        import jax.numpy as jnp

        return np.asarray(_physical_jacobian()(self.drops[0].system, tuple(self.specs),
                                               jnp.asarray(np.asarray(x)[:self.n_phys])))

    def restart(self, k: int, eta0: np.ndarray, q_ref: np.ndarray) -> None:
        """Give drop ``k`` a new start: nuisance start values ``eta0`` and reference attitude
        ``q_ref`` (the yaw multi-start of :func:`fit.identify`). The layout is unchanged; the
        drop's entries of :attr:`x0` take the new start."""
        p = self.drops[k]
        p.eta0 = np.asarray(eta0, dtype=np.float64).copy()
        p.q_ref = np.asarray(q_ref, dtype=np.float64).copy()
        self.x0 = self.x0.copy()
        self.x0[self.nuisance_columns[k]] = p.eta0[p.free]
        for g in self.groups:
            if k in g.members:
                i = g.members.index(k)
                g.data["q_ref"][i] = p.q_ref
                g.data["eta0"][i] = p.eta0
        self._arrays_device = None

    @property
    def duration(self) -> float:
        """The longest record, s from its first sample."""
        return max(p.drop.duration for p in self.drops)

    def _build_groups(self):
        import jax
        import jax.numpy as jnp
        P = self.n_phys
        by_struct: dict = {}
        for k, p in enumerate(self.drops):
            treedef = jax.tree_util.tree_structure(p.system)
            key = (str(treedef), tuple(np.shape(leaf) for leaf in jax.tree.leaves(p.system)))
            by_struct.setdefault(key, []).append(k)
        self.groups = []
        for members in by_struct.values():
            names = tuple(n for n in KNOWN_SIGNALS
                          if any(n in self.drops[k].names for k in members))
            n_max = max(self.drops[k].drop.n_samples for k in members)
            K = len(members)
            time = np.zeros((K, n_max))
            data = {"time": time, "q_ref": np.zeros((K, 4)),
                    "eta0": np.zeros((K, NUISANCE_SIZE)), "sensor": np.zeros((K, 3))}
            for name in names:
                shape = (K, n_max) if columns_of(name) is None else (K, n_max, 3)
                data[f"y_{name}"] = np.zeros(shape)
                data[f"w_{name}"] = np.zeros(shape)
            # Local columns: the physical ones and the free dynamic nuisance (through the
            # simulation), then the free nuisance that only enters the prediction.
            dyn = [[P + j for j in np.flatnonzero(self.drops[k].free)
                    if DYNAMIC.start <= j < DYNAMIC.stop] for k in members]
            out = [[P + j for j in np.flatnonzero(self.drops[k].free)
                    if not DYNAMIC.start <= j < DYNAMIC.stop] for k in members]
            Ld = P + max(len(c) for c in dyn)
            Ls = max(len(c) for c in out)
            gather = -np.ones((K, P + NUISANCE_SIZE), dtype=np.int64)
            basis_dyn = np.zeros((K, P + NUISANCE_SIZE, Ld))
            basis_out = np.zeros((K, P + NUISANCE_SIZE, Ls))
            columns = np.full((K, Ld + Ls), self.n_x, dtype=np.int64)
            for i, k in enumerate(members):
                p = self.drops[k]
                n = p.drop.n_samples
                time[i, :n] = p.time
                time[i, n:] = p.time[-1]
                data["q_ref"][i] = p.q_ref
                data["eta0"][i] = p.eta0
                data["sensor"][i] = p.sensor_position
                for name in p.names:
                    y = p.values(name)
                    ok = np.isfinite(y)
                    w = np.where(ok, 1.0, 0.0)
                    w = w / (p.sigma[name] if y.ndim == 2 else p.sigma[name][0])
                    data[f"y_{name}"][i, :n] = np.where(ok, y, 0.0)
                    data[f"w_{name}"][i, :n] = w
                glob = dict(zip([P + j for j in np.flatnonzero(p.free)],
                                self.nuisance_columns[k]))
                glob.update({j: j for j in range(P)})
                for l, j in enumerate(list(range(P)) + dyn[i]):
                    gather[i, j] = glob[j]
                    basis_dyn[i, j, l] = 1.0
                    columns[i, l] = glob[j]
                for l, j in enumerate(out[i]):
                    gather[i, j] = glob[j]
                    basis_out[i, j, l] = 1.0
                    columns[i, Ld + l] = glob[j]
            rows = sum(n_max * (columns_of(n) or 1) for n in names)
            systems = jax.tree.map(lambda *leaves: jnp.stack(leaves),
                                   *[self.drops[k].system for k in members])
            shift = any(self.drops[k].free[TIME_OFFSET].any() for k in members)
            self.groups.append(_Group(members=members, names=names, n_max=n_max, rows=rows,
                                      data=data, systems=systems, gather=gather,
                                      basis_dyn=basis_dyn, basis_out=basis_out,
                                      columns=columns, shift=shift))

    # -- the model ------------------------------------------------------------------------
    @property
    def layout(self) -> Layout:
        """The static description of the problem (hashable): equal layouts (and solver
        configurations) share one compiled program, whatever the data."""
        return Layout(specs=tuple(self.specs), n_phys=self.n_phys, n_x=self.n_x,
                      groups=tuple((g.names, g.n_max, g.shift) for g in self.groups))

    @property
    def arrays(self) -> list:
        """The data of the problem, a pytree of arrays (one dict per group)."""
        return [{"data": g.data, "systems": g.systems, "gather": g.gather,
                 "basis_dyn": g.basis_dyn, "basis_out": g.basis_out, "columns": g.columns}
                for g in self.groups]

    def _horizon(self, horizon):
        return self.duration + 1.0 if horizon is None else float(horizon)

    def evaluate(self, x, horizon: float | None = None) -> dict:
        """Residuals and Gauss-Newton quantities at the internal point ``x`` over the first
        ``horizon`` seconds of each drop (default: the whole record), from one jit-compiled
        program (:func:`fit.residuals.evaluate`), shared by every problem of the same
        :attr:`layout` and solver configuration (compiled on first use).

        Returns a dict of NumPy arrays: ``value`` (the normalised cost ``chi2 / (2 n)``),
        ``grad`` (its gradient ``J^T r / n``, (n_x,)), ``chi2 = sum r^2``, ``n_active``
        (samples in the horizon, ``n``), ``r`` (residuals, padded layout), ``JtJ``
        ((n_x, n_x), the Gauss-Newton matrix = Fisher information), ``Jtr``, ``ok`` (per
        drop, in :meth:`drop_order`), ``used`` (which residual rows carry data), ``pred``
        (per group, name -> (K, N[, 3]) predictions), ``J`` (per group, the local Jacobians
        (K, rows, L); :meth:`jacobian` assembles the global one).

        The program runs on the default device of the first call, named explicitly: the
        L-BFGS cost is evaluated from a host callback, whose context names a device of its
        own, and the same program would otherwise be traced and compiled a second time."""
        import jax
        import jax.numpy as jnp
        if self._device is None:
            self._device = jax.devices()[0]
        with jax.default_device(self._device):
            if self._arrays_device is None:
                self._arrays_device = jax.tree.map(jnp.asarray, self.arrays)
            # Traced without equinox's host-callback checks (``ok`` per drop is the check),
            # so that the persistent compilation cache can keep the program.
            with cacheable_errors():
                out = evaluate(self.layout, self.config, self._arrays_device,
                               jnp.asarray(x, dtype=jnp.float64),
                               jnp.asarray(self._horizon(horizon), jnp.float64))
            return jax.tree.map(np.asarray, out)

    def jacobian(self, out: Mapping) -> np.ndarray:
        """The global Jacobian ``dr/dx`` (rows of ``out["r"]``, n_x) from :meth:`evaluate`'s
        per-drop blocks."""
        blocks = []
        for gi, g in enumerate(self.groups):
            J = np.asarray(out["J"][gi])                       # (K, M, L)
            K, M, L = J.shape
            full = np.zeros((K, M, self.n_x + 1))
            for i in range(K):
                full[i][:, g.columns[i]] += J[i]
            blocks.append(full[:, :, :self.n_x].reshape(K * M, self.n_x))
        return np.concatenate(blocks, axis=0)

    def residual_fn(self, horizon: float | None = None):
        """A jax function ``x -> r`` (residuals only, padded layout; for checks). Not
        jitted."""
        import jax.numpy as jnp
        layout, config, arrays = self.layout, self.config, self.arrays
        h = jnp.asarray(self._horizon(horizon))

        def fn(x):
            x_ext = jnp.concatenate([x, jnp.zeros((1,), x.dtype)])
            return jnp.concatenate([
                group_residuals(layout, config, gi, arrays[gi], x_ext, h, False)[0].reshape(-1)
                for gi in range(len(layout.groups))])
        return fn

    def drop_order(self) -> list[int]:
        """Drop indices in the order their rows appear in ``r`` / ``J`` and ``ok``."""
        return [k for g in self.groups for k in g.members]

    def row_blocks(self) -> list[tuple[int, slice]]:
        """``(drop index, rows)`` for each drop's block of the residual vector."""
        out, start = [], 0
        for g in self.groups:
            for k in g.members:
                out.append((k, slice(start, start + g.rows)))
                start += g.rows
        return out

    def unpack_rows(self, k: int, rows: np.ndarray) -> dict:
        """Split drop ``k``'s block of a residual-layout vector into name -> (N,) / (N, 3)."""
        for g in self.groups:
            if k in g.members:
                out, start = {}, 0
                n = self.drops[k].drop.n_samples
                for name in g.names:
                    c = columns_of(name)
                    size = g.n_max * (c or 1)
                    block = np.asarray(rows[start:start + size])
                    block = block.reshape((g.n_max,) if c is None else (g.n_max, c))[:n]
                    if name in self.drops[k].names:
                        out[name] = block
                    start += size
                return out
        raise IndexError(k)

    def predictions(self, out: Mapping, k: int) -> dict:
        """Drop ``k``'s predicted signals (name -> (N,) / (N, 3)) from :meth:`evaluate`."""
        for gi, g in enumerate(self.groups):
            if k in g.members:
                i = g.members.index(k)
                n = self.drops[k].drop.n_samples
                return {name: np.asarray(out["pred"][gi][name][i][:n])
                        for name in self.drops[k].names}
        raise IndexError(k)
