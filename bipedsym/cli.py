"""The `bipedsym` command line: one thin subcommand per pipeline stage, in pipeline order.

Each subcommand loads and validates its settings (defaults, then `--config FILE`), then calls
the library. `python -m bipedsym` is the same program.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from bipedsym import __version__, config
from bipedsym.params import Params

SOURCE_ROOT = Path(__file__).resolve().parents[1]


def _params_from(args) -> Params:
    if args.config is None:
        return Params()
    return config.load(args.config).get("params", Params())


def cmd_params(args) -> int:
    """Print the body parameters in effect, as a TOML table with units."""
    import dataclasses

    p = _params_from(args)
    print("[params]")
    for f in dataclasses.fields(p):
        print(f"{f.name} = {getattr(p, f.name)!r:<8}  # {f.metadata['unit']}, {f.metadata['meaning']}")
    return 0


def cmd_derive(args) -> int:
    """Run the build-time derivation (needs a source checkout with derive/ and SymPy)."""
    if not (SOURCE_ROOT / "derive" / "__main__.py").exists():
        print("bipedsym derive needs a source checkout (derive/ is build-time code, not installed)", file=sys.stderr)
        return 2
    extra = ["--check"] if args.check else []
    return subprocess.call([sys.executable, "-m", "derive", *extra], cwd=SOURCE_ROOT)


def cmd_bench(args) -> int:
    """Measure simulation speed side by side with MuJoCo; print and write results/bench.json."""
    from bipedsym import bench

    result = bench.run(out=args.out, repeats=args.repeats, batch=args.batch)
    print(bench.report(result))
    print(f"written to {args.out}")
    return 0


def parser() -> argparse.ArgumentParser:
    top = argparse.ArgumentParser(prog="bipedsym", description=__doc__.splitlines()[0])
    top.add_argument("--version", action="version", version=f"bipedsym {__version__}")
    sub = top.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def add(name, func, help):
        p = sub.add_parser(name, help=help, description=func.__doc__,
                           formatter_class=argparse.ArgumentDefaultsHelpFormatter)
        p.add_argument("--config", type=Path, default=None, help="TOML settings file")
        p.set_defaults(func=func)
        return p

    add("params", cmd_params, "show the body parameters in effect")
    d = add("derive", cmd_derive, "derive the equations and write generated/")
    d.add_argument("--check", action="store_true", help="only check that generated/ is current")
    b = add("bench", cmd_bench, "measure simulation speed against MuJoCo")
    b.add_argument("--out", type=Path, default=Path("results/bench.json"), help="result file")
    b.add_argument("--repeats", type=int, default=3, help="timing repeats (best is kept)")
    b.add_argument("--batch", type=int, default=64, help="robots in the batch measurements")
    return top


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except ValueError as exc:
        print(f"bipedsym {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
