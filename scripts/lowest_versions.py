"""Install bipedsym with the lowest versions pyproject.toml allows, in a fresh venv, and smoke-test
the installed package from a folder outside the repository (`make test-lowest`).

    python scripts/lowest_versions.py [--dir build/lowest] [--extras plots,cluster]

The floors live once, in pyproject.toml: every ``name>=X`` of [build-system] requires, of [project]
dependencies and of the tested extras (``bipedsym[...]`` inside an extra is followed) becomes
``name==X``. In a new venv under --dir (deleted first): setuptools at its floor, the sdist built by
its PEP 517 hook, the wheel built from the unpacked sdist without build isolation (so by that
setuptools), then the wheel with the tested extras and every floor as ``==``; the direct
dependencies are thereby exactly the floors, their own dependencies what pip resolves beside them.
`pip freeze` is printed and each installed version checked against its floor. Then, from
``--dir/work`` (so that ``import bipedsym`` is the installed wheel, which is checked), with an empty
compiled-code cache (so gcc builds the C code): the model on both backends (the serialized CasADi
functions loaded by the floor casadi), a 4 s walk with the WalkingController compiled to C,
``bipedsym dataset`` (3 s, Figs. 4, 5 and the GIF by matplotlib), the committed paper networks
(results/models) loaded and predicting that data set, ``bipedsym ocp`` (IPOPT, figures) and, with
the cluster extra, a two-seed sweep on a local Dask cluster; at the end torch must not have been
imported.

Not tested at its floor: the train extra (torch>=2.2, and scipy, threadpoolctl beside it). The only
torch wheels pip reaches here are PyPI's, multi-GB CUDA builds (an old one as well); the CPU wheels
of download.pytorch.org are out of reach, so no torch is installed in this venv at all: the smoke
test runs the torch-free paths only, and `make test` covers training with the pinned torch of
constraints.txt.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tarfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DIR = ROOT / "build" / "lowest"
DEFAULT_EXTRAS = ("plots", "cluster")
#: Extras that cannot be installed here at their floors (see the docstring); refused by --extras.
UNTESTABLE = {"train": "torch's CPU wheels are out of reach (PyPI has only multi-GB CUDA builds)"}
_FLOOR = re.compile(r"^\s*([A-Za-z0-9][A-Za-z0-9._-]*)\s*(\[[^\]]*\])?\s*>=\s*([0-9][^,;\s]*)\s*(,[^;]*)?$")
_SELF = re.compile(r"^\s*bipedsym\s*\[([^\]]*)\]\s*$")


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def floors(pyproject: dict, extras: tuple[str, ...]) -> dict[str, tuple[str, str]]:
    """{normalised name: (requirement as ``name[extras]==X``, X)} for [build-system] requires, the core
    dependencies and `extras` (self-references followed). A requirement without a ``>=`` floor, or
    with a marker, is an error: every dependency must state the lowest version it works with."""
    optional = pyproject["project"].get("optional-dependencies", {})
    reqs = list(pyproject["build-system"]["requires"]) + list(pyproject["project"]["dependencies"])
    todo, seen = list(extras), set()
    while todo:
        extra = todo.pop()
        if extra in seen:
            continue
        if extra not in optional:
            raise SystemExit(f"pyproject.toml has no extra {extra!r}")
        seen.add(extra)
        for req in optional[extra]:
            if m := _SELF.match(req):
                todo += [e.strip() for e in m.group(1).split(",")]
            else:
                reqs.append(req)
    out: dict[str, tuple[str, str]] = {}
    for req in reqs:
        m = _FLOOR.match(req)
        if m is None:
            raise SystemExit(f"pyproject.toml: {req!r} has no plain `>=` floor (and no marker) to test")
        name, extra_part, version = m.group(1), m.group(2) or "", m.group(3)
        out[_norm(name)] = (f"{name}{extra_part.replace(' ', '')}=={version}", version)
    return out


def _release(version: str) -> tuple[int, ...]:
    """1.26 and 1.26.0 alike (PEP 440 pads with zeros); only plain release numbers are floors here."""
    parts = [int(p) for p in version.split(".")]
    while parts and parts[-1] == 0:
        parts.pop()
    return tuple(parts)


def _run(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    print("+", " ".join(str(c) for c in cmd), flush=True)
    return subprocess.run([str(c) for c in cmd], check=True, **kw)


def install(folder: Path, extras: tuple[str, ...], pins: dict[str, tuple[str, str]]) -> Path:
    """The fresh venv with the wheel and its floors; returns its python."""
    if folder.exists():
        shutil.rmtree(folder)
    venv, dist, src = folder / "venv", folder / "dist", folder / "src"
    dist.mkdir(parents=True)
    _run([sys.executable, "-m", "venv", venv])
    py = venv / "bin" / "python"
    pip = [py, "-m", "pip", "-qq", "--disable-pip-version-check"]  # -qq: errors only (not the index's warnings)
    # The build backend at its floor first: the sdist and the wheel are built by it (no isolation).
    _run([*pip, "install", pins["setuptools"][0]])
    hook = f"from setuptools import build_meta; print(build_meta.build_sdist({str(dist)!r}))"
    name = subprocess.run([py, "-c", hook], cwd=ROOT, check=True, capture_output=True, text=True)
    sdist = dist / name.stdout.strip().splitlines()[-1]
    with tarfile.open(sdist) as tar:
        tar.extractall(src, filter="data")
    (unpacked,) = src.iterdir()
    _run([*pip, "wheel", "--no-deps", "--no-build-isolation", unpacked, "-w", dist], cwd=folder)
    (wheel,) = dist.glob("bipedsym-*.whl")
    runtime = [req for key, (req, _) in pins.items() if key != "setuptools"]
    _run([*pip, "install", f"{wheel}[{','.join(extras)}]" if extras else wheel, *runtime], cwd=folder)
    return py


def check_versions(py: Path, pins: dict[str, tuple[str, str]]) -> None:
    """Print `pip freeze`; fail unless every pinned distribution is installed at its floor and torch is absent."""
    freeze = subprocess.run([py, "-m", "pip", "freeze", "--all"], check=True, capture_output=True, text=True).stdout
    print("installed (pip freeze --all):\n" + freeze, flush=True)
    installed = {}
    for line in freeze.splitlines():
        if "==" in line:
            n, v = line.split("==", 1)
            installed[_norm(n)] = v.strip()
    wrong = [f"{k} {installed.get(k, 'missing')} (floor {v})" for k, (_, v) in pins.items()
             if k not in installed or _release(installed[k]) != _release(v)]
    if wrong:
        raise SystemExit("not at the floors: " + "; ".join(wrong))
    if "torch" in installed:
        raise SystemExit("torch is installed in the lowest-versions venv; it must not be (see the docstring)")
    print("floors installed: " + ", ".join(f"{k}=={installed[k]}" for k in pins), flush=True)


# ---- the smoke test, run by the venv's python from outside the repository -------------------------------

def _step(title: str, t0: float) -> float:
    now = time.perf_counter()
    print(f"ok  {title} ({now - t0:.1f} s)", flush=True)
    return now


def _cli(*args: str) -> None:
    bipedsym = Path(sys.executable).with_name("bipedsym")  # the installed console script
    _run([bipedsym, *args], stdout=subprocess.DEVNULL)


def smoke(repo: Path, cluster: bool) -> None:
    import numpy as np

    import bipedsym
    from bipedsym import Params, model, simulate

    here = Path.cwd().resolve()
    installed = Path(bipedsym.__file__).resolve()
    assert installed.parent != repo / "bipedsym", f"bipedsym imported from the checkout ({installed}), not the wheel"
    assert Path(sys.prefix).resolve() in installed.parents, f"bipedsym imported from {installed}, not this venv"
    print(f"bipedsym {bipedsym.__version__} from {installed.parent}, python {sys.version.split()[0]}, "
          f"numpy {np.__version__}", flush=True)
    t = time.perf_counter()

    p = Params()
    q, qd = model.standing_state(p)
    A_np = model.mass_matrix(q, p)
    A_ca = model.mass_matrix(q, p, backend="casadi")
    assert np.allclose(A_np, A_ca, rtol=0, atol=1e-12), "the NumPy and CasADi mass matrices differ"
    acc = model.accelerations(q, qd, np.zeros(4), np.zeros(4), p, backend="casadi")
    assert np.allclose(acc, [0, -9.81, 0, 0, 0, 0, 0], atol=1e-9), acc
    t = _step("model: generated NumPy code and serialized CasADi functions agree", t)

    from bipedsym.control import WalkGains, WalkingController, start_state
    from bipedsym.pipeline import dataset

    terrain = dataset.make_terrain(dataset.DatasetSettings(seed=3), speed=0.9)
    walker = WalkingController(p, terrain, WalkGains())
    q0, qd0 = start_state(p, terrain)
    traj = simulate(p, terrain, walker, q0, qd0, 4.0, backend="compiled")
    assert traj.outcome == "ok" and traj.t[-1] == 4.0, traj.outcome.message
    cache = Path(os.environ["BIPEDSYM_CACHE"])
    built = sorted(f.name for f in cache.rglob("*.so"))
    assert built, f"no compiled library under {cache}"
    t = _step(f"4 s walk, compiled simulator and controller ({walker.steps} steps; built {built})", t)

    _cli("dataset", "--duration", "3", "--out", "walk.npz", "--figures", "figures")
    for f in ("walk.npz", "walk.json", "figures/fig4_moments.png", "figures/fig5_coordinates.png",
              "figures/walk.gif"):
        assert (here / f).stat().st_size > 0, f
    t = _step("bipedsym dataset --duration 3 --figures: data set, Figs. 4 and 5, GIF", t)

    surrogate = bipedsym.load_surrogate(repo / "results" / "models")
    with np.load("walk.npz") as data:
        pred = surrogate.predict(data)
        n = len(data["q"])
    assert pred.shape == (n, 7) and np.isfinite(pred[1:]).all(), pred.shape
    t = _step(f"load_surrogate(results/models).predict on the 3 s data set ({n} samples)", t)

    _cli("ocp", "--out", "gait.npz", "--figures", "figures")
    for f in ("gait.npz", "gait.json", "figures/gait.png", "figures/gait.gif"):
        assert (here / f).stat().st_size > 0, f
    t = _step("bipedsym ocp --figures: IPOPT gait, figures", t)

    if cluster:
        from distributed import LocalCluster

        with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                          protocol="tcp", dashboard_address=None) as local:
            _cli("dataset", "--seeds", "0,3", "--duration", "0.3", "--out-dir", "sweep",
                 "--scheduler", local.scheduler_address)
        summary = json.loads((here / "sweep" / "summary.json").read_text())
        walks = sorted(f.name for f in (here / "sweep").glob("walk_*.npz"))
        assert [r["seed"] for r in summary] == [0, 3] and len(walks) == 2, (summary, walks)
        t = _step("bipedsym dataset --seeds 0,3 --scheduler (a local Dask cluster)", t)

    assert "torch" not in sys.modules, "a torch-free path imported torch"
    print("smoke test passed", flush=True)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dir", type=Path, default=DEFAULT_DIR, help="work folder, deleted first (default: build/lowest)")
    ap.add_argument("--extras", default=",".join(DEFAULT_EXTRAS), help="extras to install at their floors")
    ap.add_argument("--smoke", type=Path, metavar="REPO", help=argparse.SUPPRESS)  # internal: the venv's half
    ap.add_argument("--cluster", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.smoke is not None:
        smoke(args.smoke.resolve(), args.cluster)
        return
    extras = tuple(e.strip() for e in args.extras.split(",") if e.strip())
    for e in extras:
        if e in UNTESTABLE:
            raise SystemExit(f"--extras {e}: not testable at its floor here: {UNTESTABLE[e]}")
    start = time.perf_counter()
    pins = floors(tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8")), extras)
    print("floors from pyproject.toml: " + " ".join(req for req, _ in pins.values()), flush=True)
    folder = args.dir.resolve()
    py = install(folder, extras, pins)
    check_versions(py, pins)
    work, cache = folder / "work", folder / "cache"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["BIPEDSYM_CACHE"] = str(cache)
    cmd = [py, Path(__file__).resolve(), "--smoke", ROOT] + (["--cluster"] if "cluster" in extras else [])
    _run(cmd, cwd=work, env=env)
    print(f"test-lowest passed in {time.perf_counter() - start:.0f} s", flush=True)


if __name__ == "__main__":
    main()
