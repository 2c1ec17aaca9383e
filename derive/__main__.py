"""`python -m derive [--out DIR] [--check]`: derive the biped, cross-check Appendix A, emit code.

Writes into a temporary folder next to DIR and swaps it in whole, so an interrupted run never
leaves a half-written generated/. `--check` derives into a temporary folder and fails, naming the
files, when DIR differs from what the derivation gives today.
"""

from __future__ import annotations

import argparse
import filecmp
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import sympy as sp

from . import crosscheck, emit, regressor
from .symbols import KNOWN

DERIVE_DIR = Path(__file__).resolve().parent
DEFAULT_OUT = DERIVE_DIR.parent / "generated"


def write_all(out: Path) -> list[str]:
    """Write every generated file under `out` (which must exist); return their relative paths."""
    digest = emit.inputs_digest(DERIVE_DIR)
    outs = emit.outputs() + regressor.outputs()
    constants = {"KNOWN": tuple(s.name for s in KNOWN), "BASE_PARAMETERS": regressor.names()}
    files: dict[str, bytes] = {}
    files["__init__.py"] = (
        emit.header("#", digest) + '"""Generated model of the five-link biped: see generated/README.md."""\n'
    ).encode()
    files["numpy_model.py"] = emit.numpy_module(outs, digest, constants).encode()

    verdicts = crosscheck.check()
    files["appendix_a_check.json"] = (json.dumps([v.record() for v in verdicts], indent=1) + "\n").encode()
    files["appendix_a_check.md"] = (
        emit.header("<!--", digest).replace("\n", " -->\n").replace(" -->\n<!--", "\n")
        + "\n# Appendix A cross-check\n\n"
        + crosscheck.markdown(verdicts)
    ).encode()

    (out / "casadi").mkdir()
    casadi_functions = emit.casadi_functions(outs)
    for name, function in casadi_functions.items():
        function.save(str(out / "casadi" / f"{name}.casadi"))
    files["casadi_model.py"] = emit.casadi_module(casadi_functions, digest).encode()
    for rel, data in files.items():
        (out / rel).write_bytes(data)

    written = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    arguments = emit.arguments()
    manifest = {
        "generated_by": emit.GENERATOR,
        "note": "GENERATED - DO NOT EDIT. Regenerate with `make derive`.",
        "inputs_sha256": digest,
        "sympy": sp.__version__,
        "casadi": ca.__version__,
        # the order of the body parameters, the input p of every function (bipedsym.Params.as_array)
        "parameters": [e["name"] for e in arguments["p"]["elements"]],
        "known": list(constants["KNOWN"]),
        "base_parameters": list(constants["BASE_PARAMETERS"]),
        "base_parameter_units": [emit.unit_of(e) for e in regressor.base()[1]],
        # every input by name: its elements in order, each with its unit and meaning
        "arguments": arguments,
        "functions": {o.name: {"inputs": list(o.inputs), "output": o.result, "shape": list(o.shape),
                               "unit": emit.OUTPUT_UNITS[o.name], "doc": o.doc} for o in outs},
        "files": written,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return written + ["manifest.json"]


def _differences(a: Path, b: Path) -> list[str]:
    def files(root: Path) -> set[str]:
        return {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file() and "__pycache__" not in p.parts}

    names = sorted(files(a) | files(b))
    same = lambda n: (a / n).is_file() and (b / n).is_file() and filecmp.cmp(a / n, b / n, shallow=False)  # noqa: E731
    return [n for n in names if not same(n)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m derive", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder (default: %(default)s)")
    parser.add_argument("--check", action="store_true", help="only compare OUT with a fresh derivation")
    args = parser.parse_args(argv)
    out = args.out.resolve()
    start = time.perf_counter()
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".derive-", dir=out.parent) as tmp:
        fresh = Path(tmp) / "generated"
        fresh.mkdir()
        write_all(fresh)
        if args.check:
            diff = _differences(fresh, out) if out.exists() else ["(missing folder)"]
            if diff:
                print(f"{out} is out of date ({', '.join(diff)}); run `make derive`.", file=sys.stderr)
                return 1
            print(f"{out} matches the derivation ({time.perf_counter() - start:.1f} s)")
            return 0
        old = Path(tmp) / "old"
        if out.exists():
            out.rename(old)
        fresh.rename(out)
        shutil.rmtree(old, ignore_errors=True)
    print(f"derived into {out} in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
