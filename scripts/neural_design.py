"""A controller setting (target speed x placement fraction k0) chosen in the neural simulator, checked
in the physics (`bipedsym.pipeline.neural_design`), written to one pair of files.

    .venv/bin/python scripts/neural_design.py            # -> results/neural_design.json, .md (make neural-design)
    .venv/bin/python scripts/neural_design.py --speeds 0.8,0.9 --k0s 0.5,0.55 --duration 10 --out /tmp/d

Every option is a `DesignSettings` field (its rule and default in ``--help``); a bad value is refused
before any walk, naming the option. ``--render`` walks nothing: it computes the ranking again from the
JSON's candidates (`ranking`, a function of their numbers) and writes the pair again.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from bipedsym import load_surrogate
from bipedsym.learn.neural_sim import MANIFEST, NeuralSimulator
from bipedsym.pipeline import neural_design as nd


def _options(parser: argparse.ArgumentParser) -> list[str]:
    """One option per `DesignSettings` field (its default and rule in the help); their dest names."""
    defaults = nd.DesignSettings()
    names = []
    for name in nd.DesignSettings.names():
        rule, unit, meaning = nd.DesignSettings.declared(name)
        flag_ = f"--{name.replace('_', '-')}"
        help_ = f"{rule.explain(unit, meaning)}; default {rule.show(getattr(defaults, name))}"
        if name == "physics_grid":
            parser.add_argument(flag_, action=argparse.BooleanOptionalAction, default=None, help=help_)
        else:
            parser.add_argument(flag_, default=None, help=help_)
        names.append(name)
    return names


def _value(name: str, text):
    """The command line's text as the field takes it: lists and seeds as strings, numbers as numbers."""
    if name in ("speeds", "k0s", "design_seeds", "check_seeds", "objective") or isinstance(text, bool):
        return text
    if name == "threads":
        try:
            return int(text)
        except ValueError:
            raise ValueError(f"--threads {text!r} is not an integer") from None
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"--{name.replace('_', '-')} {text!r} is not a number") from None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", type=Path, default=Path("results/neural_sim"), help="the neural simulator's folder")
    parser.add_argument("--out", type=Path, default=Path("results/neural_design"),
                        help="writes OUT.json and OUT.md (default results/neural_design)")
    parser.add_argument("--render", action="store_true",
                        help="walk nothing: the ranking again from OUT.json's candidates, OUT.json and OUT.md written")
    names = _options(parser)
    args = parser.parse_args(argv)
    if args.render:
        path = args.out.with_name(args.out.name + ".json")
        try:
            result = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            why = exc.strerror if isinstance(exc, OSError) else exc
            print(f"neural_design: --render needs the result {path} ({why}); write it with `make neural-design`",
                  file=sys.stderr)
            return 2
        if result.get("ranking") is not None:
            result["ranking"] = nd.ranking(result["candidates"])
        nd.write(args.out, result)
        return 0
    try:
        settings = nd.DesignSettings(**{n: _value(n, getattr(args, n)) for n in names if getattr(args, n) is not None})
        if not (args.model / MANIFEST).is_file():
            raise ValueError(f"--model {args.model} holds no neural simulator (no {MANIFEST}); `make neural` "
                             "trains one")
        model = load_surrogate(args.model)
        if not isinstance(model, NeuralSimulator):
            raise ValueError(f"--model {args.model} is not a neural simulator")
        nd.refuse_model_seeds(settings, model, args.model)
    except ValueError as exc:
        print(f"neural_design: {exc}", file=sys.stderr)
        return 2
    result = nd.design(model, settings, folder=args.model, log=lambda m: print(m, flush=True))
    for path in nd.write(args.out, result):
        print(f"wrote {path}")
    print(nd.markdown(result), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
