"""``paradyn sweep`` (batched large-disturbance sweeps to a resumable HDF5 file) and
``paradyn plot-sweep`` (heatmaps of a sweep file)."""

from __future__ import annotations

import os

import numpy as np

from ..cache import cacheable_errors
from ..errors import CommandError, finite_number, positive_number
from .common import add_solver_args, enable_x64, finite_float, solver_config


def register(sub) -> None:
    p = sub.add_parser(
        "sweep", help="batched sweep of the section 9 metrics over configuration values",
        description="Large-disturbance metrics (damping ratio, period, amplitude, class) over a "
                    "grid or random sample of configuration values, written chunk by chunk to "
                    "a resumable HDF5 file.")
    p.add_argument("config", help="base system configuration (JSON)")
    p.add_argument("--grid", action="append", default=[], metavar="NAME=START:STOP:N",
                   help="a grid axis (repeat for a product grid), e.g. mu11=0:0.5:41")
    p.add_argument("--random", action="append", default=[], metavar="NAME=LO:HI",
                   help="a uniformly random value (repeat), with --cases and --seed")
    p.add_argument("--cases", type=int, default=None, help="number of random cases")
    p.add_argument("--seed", type=int, default=0, help="seed of the random cases (default 0)")
    p.add_argument("--out", required=True, help="results file (.h5)")
    p.add_argument("--resume", action="store_true",
                   help="complete an interrupted sweep in --out (same sweep only)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    p.add_argument("--theta0", type=float, default=30.0, help="release pitch, deg (default 30)")
    p.add_argument("--t1", type=float, default=60.0, help="record length, s (default 60)")
    add_solver_args(p, "SWEEP")
    p.add_argument("--lanes", type=int, default=None, help="lanes per device (default auto)")
    p.add_argument("--chunk", type=int, default=None,
                   help="cases per engine call and file write (default auto; with "
                        "--scheduler: cases per cluster task)")
    p.add_argument("--devices", type=int, default=None,
                   help="CPU devices to shard over (default: one per core of the process's "
                        "affinity mask, paradyn_jax.devices)")
    p.add_argument("--method", default="lanes", choices=("lanes", "vmap"),
                   help="lanes (fast, default) or vmap (plain reference)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run the chunks on a Dask cluster: a scheduler address "
                        "(tcp://HOST:PORT) or local:N for N worker processes on this machine "
                        "(needs the cluster extra)")
    p.set_defaults(run=run_sweep)

    q = sub.add_parser("plot-sweep", help="heatmaps of a sweep file",
                       description="Heatmaps of damping ratio, period, amplitude and class "
                                   "over two swept values.")
    q.add_argument("file", help="sweep results (.h5)")
    q.add_argument("--x", required=True, help="swept value on the x axis")
    q.add_argument("--y", required=True, help="swept value on the y axis")
    q.add_argument("--out", required=True, help="figure file (.png, .pdf, .svg)")
    q.set_defaults(run=run_plot)


def _parse_spec(spec: str, flag: str, form: str, count: int) -> tuple[str, list[str]]:
    """``NAME=A:B[:C]`` split into the name and ``count`` fields, or a refusal naming the
    flag and the expected ``form``."""
    name, eq, rest = spec.partition("=")
    parts = rest.split(":")
    if not eq or len(parts) != count or not name.strip():
        raise CommandError(f"{flag} {spec}: expected {form}")
    return name.strip(), parts


def parse_grid(specs) -> list[dict]:
    """``--grid NAME=START:STOP:N`` axes."""
    axes = []
    for spec in specs:
        name, (a, b, c) = _parse_spec(spec, "--grid", "NAME=START:STOP:N", 3)
        start = finite_float(a, f"--grid {spec}: START")
        stop = finite_float(b, f"--grid {spec}: STOP")
        try:
            n = int(c)
        except ValueError:
            raise CommandError(f"--grid {spec}: N must be an integer") from None
        if n < 1:
            raise CommandError(f"--grid {spec}: N must be >= 1")
        axes.append({"name": name, "start": start, "stop": stop, "n": n})
    return axes


def parse_random(specs) -> list[dict]:
    """``--random NAME=LO:HI`` ranges."""
    out = []
    for spec in specs:
        name, (a, b) = _parse_spec(spec, "--random", "NAME=LO:HI", 2)
        lo = finite_float(a, f"--random {spec}: LO")
        hi = finite_float(b, f"--random {spec}: HI")
        if not hi >= lo:
            raise CommandError(f"--random {spec}: need LO <= HI")
        out.append({"name": name, "lo": lo, "hi": hi})
    return out


def case_values(axes, randoms, n_random, seed) -> tuple[dict, dict]:
    """Per-case values (C order over the grid axes) and the grid description."""
    if axes and randoms:
        raise CommandError("use --grid or --random, not both")
    if axes:
        coords = [np.linspace(a["start"], a["stop"], a["n"]) for a in axes]
        mesh = np.meshgrid(*coords, indexing="ij")
        values = {a["name"]: m.reshape(-1) for a, m in zip(axes, mesh)}
        grid = {"axes": axes, "shape": [a["n"] for a in axes]}
    elif randoms:
        if not n_random or n_random < 1:
            raise CommandError("--random needs --cases N (N >= 1)")
        rng = np.random.default_rng(seed)
        values = {r["name"]: rng.uniform(r["lo"], r["hi"], n_random) for r in randoms}
        grid = {"random": randoms, "cases": n_random, "seed": seed}
    else:
        raise CommandError("nothing to sweep: give --grid NAME=START:STOP:N or --random")
    names = [a["name"] for a in axes] + [r["name"] for r in randoms]
    if len(set(names)) != len(names):
        raise CommandError(f"a value is swept twice: {names}")
    return values, grid


def run_sweep(args) -> int:
    if args.scheduler is None:
        return _run_sweep(args, None)
    from ..batch.dask import connect
    client, close = connect(args.scheduler)
    try:
        return _run_sweep(args, client)
    finally:
        close()


def _run_sweep(args, client) -> int:
    if args.devices is not None:
        import jax
        try:
            jax.config.update("jax_num_cpu_devices", args.devices)
        except RuntimeError:
            pass  # the backend is already up (in-process callers); use what it has
    enable_x64()
    import paradyn_jax as pj
    from ..batch import DaskExecutor, LanesExecutor, VmapExecutor, file as sweep_file
    from ..batch.cases import case_arrays

    if not args.out.endswith(".h5"):
        raise CommandError(f"--out {args.out}: must end in .h5")
    positive_number("--t1", args.t1, CommandError)
    finite_number("--theta0", args.theta0, CommandError)
    solve = solver_config(args)
    system = pj.load_system(args.config)
    values, grid = case_values(parse_grid(args.grid), parse_random(args.random), args.cases,
                               args.seed)
    config = pj.to_config(system, name=_config_name(args.config))
    settings = sweep_file.sweep_settings(args.theta0, args.t1, solve)
    n = len(next(iter(values.values())))
    # Validate names and values before anything is written.
    case_arrays(system, values)
    if client is not None:
        if args.method != "lanes":
            raise CommandError("--method vmap: runs on this machine only; the cluster's "
                               "tasks run the lane engine (drop --scheduler or --method)")
        executor = DaskExecutor(client, chunk_size=args.chunk, lanes=args.lanes)
    elif args.method == "vmap":
        executor = VmapExecutor(chunk_size=args.chunk or 256)
    else:
        executor = LanesExecutor(lanes=args.lanes, chunk_size=args.chunk)
    if os.path.exists(args.out):
        if args.resume:
            done = sweep_file.check_compatible(args.out, config=config, grid=grid,
                                               settings=settings)
        elif args.overwrite:
            sweep_file.create(args.out, values, config=config, grid=grid, settings=settings)
            done = np.zeros(n, bool)
        else:
            raise CommandError(f"{args.out}: exists; use --resume to complete it or "
                               f"--overwrite to replace it")
    else:
        sweep_file.create(args.out, values, config=config, grid=grid, settings=settings)
        done = np.zeros(n, bool)
    todo = np.flatnonzero(~done)
    if todo.size == 0:
        print(f"{args.out}: all {n} cases already done")
        return 0
    writer = sweep_file.Writer(args.out)
    written = [0, 0]

    def on_chunk(chunk):
        chunk = dict(chunk)
        chunk["index"] = todo[np.asarray(chunk["index"])]
        writer.write(chunk)
        written[0] += len(chunk["index"])
        written[1] += 1
        if args.quiet:
            print(f"chunk written: {written[0]}/{todo.size} cases"
                  + (f" ({written[1]} chunks)" if client is not None else ""), flush=True)

    try:
        with cacheable_errors():  # every case's status is recorded
            pj.sweep(system, {k: v[todo] for k, v in values.items()}, theta0_deg=args.theta0,
                     t1=args.t1, config=solve, executor=executor, on_chunk=on_chunk,
                     progress=not args.quiet)
    finally:
        writer.close()
    res = sweep_file.read(args.out)
    classes, counts = np.unique(res["class"], return_counts=True)
    failed = int(np.sum(res["status"] != "successful"))
    print(f"wrote {args.out}: {n} cases ({todo.size} computed now); classes: "
          + ", ".join(f"{c} {k}" for c, k in zip(classes, counts))
          + (f"; {failed} not successful (see 'status')" if failed else ""))
    return 0


def _config_name(path: str) -> str:
    """The ``name`` of a configuration file (labels are not part of the system)."""
    import json
    try:
        with open(path, encoding="utf-8") as f:
            name = json.load(f).get("name", "")
    except (OSError, ValueError, AttributeError):
        return ""
    return name if isinstance(name, str) else ""


def run_plot(args) -> int:
    from ..batch import file as sweep_file
    from ..io import atomic_path

    res = sweep_file.read(args.file)
    grid = res["attrs"]["grid"]
    for name in (args.x, args.y):
        if name not in res:
            raise CommandError(f"{args.file}: no swept value {name!r}")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from ..assessment import CLASSES

    ext = os.path.splitext(args.out)[1].lstrip(".").lower()
    if ext not in ("png", "pdf", "svg"):
        raise CommandError(f"--out {args.out}: must end in .png, .pdf or .svg")
    fig = plot_sweep_figure(res, args.x, args.y, plt, CLASSES, grid)
    with atomic_path(args.out) as tmp:
        fig.savefig(tmp, format=ext, dpi=120)
    plt.close(fig)
    print(f"wrote {args.out}")
    return 0


def plot_sweep_figure(res, xname, yname, plt, classes, grid):
    """Four panels: damping ratio, period, limit-cycle amplitude and class over (x, y)."""
    x, y = res[xname], res[yname]
    cls = np.array([classes.index(c) if c in classes else -1 for c in res["class"]], float)
    cls[~res["done"]] = np.nan
    panels = [("damping_ratio", "mean damping ratio", "viridis"),
              ("period_s", "period (s)", "magma"),
              ("amplitude_deg", "limit-cycle amplitude (deg)", "cividis"),
              ("class", "class", None)]
    fig, axs = plt.subplots(2, 2, figsize=(11, 8.5), constrained_layout=True)
    axes = grid.get("axes") or []
    names = [a["name"] for a in axes]
    regular = len(axes) == 2 and set(names) == {xname, yname}
    from matplotlib.colors import BoundaryNorm, ListedColormap
    cmap_cls = ListedColormap(["tab:green", "tab:blue", "tab:orange", "tab:purple", "tab:red"])
    for ax, (key, title, cmap) in zip(axs.flat, panels):
        z = cls if key == "class" else np.where(res["done"], res[key], np.nan)
        kw = dict(cmap=cmap_cls, norm=BoundaryNorm(np.arange(-0.5, 5.5), 5)) if key == "class" \
            else dict(cmap=cmap)
        if regular:
            shape = tuple(grid["shape"])
            Z = z.reshape(shape)
            X, Y = x.reshape(shape), y.reshape(shape)
            if names[0] != xname:
                Z, X, Y = Z.T, X.T, Y.T
            im = ax.pcolormesh(X, Y, Z, shading="nearest", **kw)
        else:
            im = ax.scatter(x, y, c=z, s=12, **kw)
        cb = fig.colorbar(im, ax=ax)
        if key == "class":
            cb.set_ticks(range(5))
            cb.set_ticklabels(classes)
        ax.set_xlabel(xname)
        ax.set_ylabel(yname)
        ax.set_title(title)
    fig.suptitle(f"{res['attrs']['config'].get('name', '')}: sweep over {xname}, {yname}")
    return fig
