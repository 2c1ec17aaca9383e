"""The package as users get it: what the core imports (no torch: the forward pass is NumPy), the sdist
(it carries what its own tests read) and the wheel (built, installed into a fresh environment, the
README's quick start run from a folder outside the repository)."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys
import sysconfig
import tarfile
import textwrap
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "results" / "models"
TRAINING_ONLY = ("torch", "scipy", "matplotlib", "threadpoolctl")  # extras: train, plots


def _run(cmd, cwd, timeout=900, env=None):  # >= 10x a loaded 2-core run: no timing is asserted
    r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)
    assert r.returncode == 0, f"{cmd} failed ({r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r


def test_core_and_loading_the_surrogate_import_no_training_dependency(tmp_path):
    """import bipedsym, a short simulation, load_surrogate(...).step, the data-set stage and the CLI
    load neither torch nor the plotting or training extras."""
    script = textwrap.dedent(f"""
        import sys
        import numpy as np
        import bipedsym
        from bipedsym import JointCommand, Params, Terrain, model, simulate
        p = Params()
        q0, qd0 = model.standing_state(p, spread=0.25, y_clearance=0.002)
        hold = JointCommand(target=q0[3:], kp=2000.0, kd=3.0)
        traj = simulate(p, Terrain.flat(), lambda t, q, qd: hold, q0, qd0, 0.2)
        assert traj.outcome == "ok", traj.outcome.message
        q = bipedsym.load_surrogate({str(MODELS)!r}).step(np.zeros((3, 4)), np.tile(q0, (3, 1)))
        assert q.shape == (3, 7) and np.isfinite(q).all()
        import bipedsym.pipeline.dataset, bipedsym.cli
        print(sorted(m for m in {TRAINING_ONLY!r} if m in sys.modules))
        """)
    r = _run([sys.executable, "-c", script], cwd=tmp_path)
    assert r.stdout.strip().splitlines()[-1] == "[]", r.stdout


def test_exporting_the_paper_networks_needs_no_torch(tmp_path):
    """`bipedsym export --models` reads the weights stored as NumPy: ONNX written, torch never imported."""
    pytest.importorskip("onnx")
    script = textwrap.dedent(f"""
        import sys
        from bipedsym.cli import main
        assert main(["export", "--models", {str(MODELS)!r}, "--out", {str(tmp_path / "out")!r}]) == 0
        print("torch" in sys.modules)
        """)
    r = _run([sys.executable, "-c", script], cwd=tmp_path, timeout=900)
    assert r.stdout.strip().splitlines()[-1] == "False", r.stdout
    assert (tmp_path / "out" / "surrogate.onnx").is_file()


def test_the_torch_free_reader_gives_the_networks_bits():
    """`SavedNetwork` (NumPy) and `NARXNetwork.load` (torch) read the same file to the same step and
    predictions; the coordinates' names are the same tuple in both modules."""
    pytest.importorskip("torch")
    from bipedsym.learn import networks, surrogate

    assert surrogate.COORDINATES == networks.COORDINATES
    saved = surrogate.load_surrogate(MODELS)
    nets = {c: networks.NARXNetwork.load(MODELS / f"{c}.npz") for c in networks.COORDINATES}
    rng = np.random.default_rng(0)
    M, q_prev = rng.normal(size=(50, 4)), rng.normal(size=(50, 7)) * 0.1
    np.testing.assert_array_equal(saved.step(M, q_prev), surrogate.Surrogate(nets, saved.meta).step(M, q_prev))
    X = rng.normal(size=(20, 5))
    net = saved.networks["alpha"]
    assert isinstance(net, surrogate.SavedNetwork)
    np.testing.assert_array_equal(net.predict(X), nets["alpha"].predict(X))  # through the rebuilt torch network
    assert net.restarts_ == nets["alpha"].restarts_


def test_a_damaged_theta_is_refused_naming_the_file(tmp_path):
    from bipedsym.learn.surrogate import SavedNetwork

    with np.load(MODELS / "x0.npz", allow_pickle=False) as f:
        arrays = {k: f[k] for k in f.files}
    arrays["theta"] = arrays["theta"][:-1]
    np.savez(tmp_path / "x0.npz", **arrays)
    with pytest.raises(ValueError, match=r"x0\.npz holds theta of shape"):
        SavedNetwork.read(tmp_path / "x0.npz")


#: What `make test` reads beside the package: the sdist must carry it.
SDIST_MUST_HOLD = ("tests/conftest.py", "tests/test_package.py", "derive/__main__.py", "constraints.txt",
                   "examples/README.md", "LICENSE", "README.md", "CHANGES.md", "docs/index.md", "mkdocs.yml",
                   "Makefile", "pyproject.toml", "generated/numpy_model.py", "results/models/surrogate.json",
                   "results/table1.md", "scripts/search_gains.py", "bipedsym/py.typed")


@pytest.fixture(scope="module")
def sdist(tmp_path_factory) -> Path:
    """The sdist, by setuptools' PEP 517 hook (what `python -m build --sdist` calls) in this environment."""
    out = tmp_path_factory.mktemp("sdist")
    hook = f"from setuptools import build_meta; print(build_meta.build_sdist({str(out)!r}))"
    return out / _run([sys.executable, "-c", hook], cwd=ROOT).stdout.strip().splitlines()[-1]


def test_the_sdist_carries_its_own_tests(sdist):
    with tarfile.open(sdist) as tar:
        members = {m.name.split("/", 1)[1] for m in tar.getmembers() if "/" in m.name}
    missing = [f for f in SDIST_MUST_HOLD if f not in members]
    assert not missing, f"the sdist lacks {missing}"
    assert not [m for m in members if "__pycache__" in m or m.endswith(".pyc")]
    if not (ROOT / ".git").exists():  # running in an unpacked sdist: no git listing to compare with
        return
    tracked = set(_run(["git", "ls-files", "tests", "derive", "examples", "docs"], cwd=ROOT).stdout.split())
    assert tracked <= members, f"tracked files missing from the sdist: {sorted(tracked - members)[:10]}"


def _readme_quick_start() -> str:
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(encoding="utf-8"), flags=re.S)
    return blocks[0]


def test_the_wheel_installs_and_runs_the_quick_start_outside_the_repository(sdist, tmp_path):
    """Build the wheel from the unpacked sdist (as pip does; no stale build/ of the checkout), install
    it (--no-deps) into a fresh venv that reuses this environment's dependencies, and run the README
    quick start and a 1 s simulation from a folder outside the repo, checking that the wheel's
    bipedsym is what runs (not this checkout's editable install)."""
    dist, venv, elsewhere = tmp_path / "dist", tmp_path / "venv", tmp_path / "elsewhere"
    elsewhere.mkdir()
    with tarfile.open(sdist) as tar:
        tar.extractall(tmp_path / "src", filter="data")
    (src,) = (tmp_path / "src").iterdir()
    _run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation", str(src),
          "-w", str(dist)], cwd=tmp_path, timeout=1200)
    (wheel,) = dist.glob("bipedsym-*.whl")
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], cwd=tmp_path)
    py = venv / "bin" / "python"
    # The dependencies: this environment's site-packages as a plain path entry. (A venv made with
    # --system-site-packages from here would see the base interpreter's, not this venv's, packages.)
    # A path in a .pth file is only added to sys.path; the .pth files inside it, among them the
    # editable install's finder of this checkout, are not run.
    target = Path(_run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                       cwd=tmp_path).stdout.strip())
    (target / "_bipedsym_test_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run([sys.executable, "-m", "pip", "--python", str(py), "install", "--quiet", "--no-deps", "--no-index",
          str(wheel)], cwd=tmp_path, timeout=900)

    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP")}
    env["PYTHONNOUSERSITE"] = "1"
    (elsewhere / "quick_start.py").write_text(_readme_quick_start(), encoding="utf-8")
    _run([py, "quick_start.py"], cwd=elsewhere, env=env)
    check = textwrap.dedent("""
        import json, sys, importlib.resources
        import bipedsym
        from bipedsym import JointCommand, Params, Terrain, model, simulate
        p = Params()
        q0, qd0 = model.standing_state(p, spread=0.25, y_clearance=0.002)
        hold = JointCommand(target=q0[3:], kp=2000.0, kd=3.0)
        traj = simulate(p, Terrain.rough(seed=3, amplitude=0.02), lambda t, q, qd: hold, q0, qd0, 1.0)
        print(json.dumps({"file": bipedsym.__file__, "version": bipedsym.__version__, "outcome": str(traj.outcome),
                          "t_end": float(traj.t[-1]), "torch": "torch" in sys.modules,
                          "typed": importlib.resources.files("bipedsym").joinpath("py.typed").is_file(),
                          "paths": [p for p in sys.path if p.startswith(sys.argv[1])]}))
        """)
    out = json.loads(_run([py, "-c", check, str(ROOT)], cwd=elsewhere, env=env).stdout.strip().splitlines()[-1])
    assert Path(out["file"]).resolve().is_relative_to(venv.resolve()), out
    assert out["outcome"] == "ok" and out["t_end"] == pytest.approx(1.0), out
    assert out["typed"] and not out["torch"], out
    assert out["version"] != "0.0.0+unknown", out  # the wheel's metadata
    assert [p for p in out["paths"] if not p.startswith(str(ROOT / ".venv"))] == [], out  # no path into the checkout
    _run([venv / "bin" / "bipedsym", "--help"], cwd=elsewhere, env=env)  # the console script


def test_every_extra_is_a_feature_of_the_wheel_and_the_checkouts_tools_are_groups():
    """An extra of the wheel's metadata must deliver its feature from the wheel: each names a
    module the wheel ships. The checkout's tools (the derivation, the docs site, the gains search,
    the tests), which a wheel cannot run, are PEP 735 dependency groups instead, and the messages
    that name them say so."""
    import tomllib

    from bipedsym import cli

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    packaged = set(project["tool"]["setuptools"]["packages"])
    feature = {"plots": "bipedsym.pipeline.figures", "train": "bipedsym.pipeline.train",
               "bench": "bipedsym.pipeline.bench", "cluster": "bipedsym.pipeline.dataset",
               "export": "bipedsym.pipeline.export", "gym": "bipedsym.envs"}
    extras = project["project"]["optional-dependencies"]
    assert set(extras) == {*feature, "all"}
    assert extras["all"] == [f"bipedsym[{','.join(feature)}]"]
    for extra, module in feature.items():
        assert module.rsplit(".", 1)[0] in packaged and importlib.util.find_spec(module) is not None, extra
    groups = project["dependency-groups"]
    assert set(cli.CHECKOUT_GROUPS) | {"dev"} == set(groups)
    assert not {"derive", "scripts"} & packaged and (ROOT / "mkdocs.yml").is_file()
    assert {g["include-group"] for g in groups["dev"] if isinstance(g, dict)} == set(cli.CHECKOUT_GROUPS)
