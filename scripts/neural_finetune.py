"""The neural simulator fine-tuned on a short walk of a robot with a heavier torso, judged against that robot's
physics (`bipedsym.pipeline.neural_finetune`), written as one set of files.

    .venv/bin/python scripts/neural_finetune.py     # -> results/neural_finetune/, .json, .md (make neural-finetune)
    .venv/bin/python scripts/neural_finetune.py --walk-duration 5 --epochs 2 --check-seeds 8100 --out /tmp/f

Every option is a `FinetuneSettings` field (its rule and default in ``--help``); a bad value is refused before any
walk, naming the option. ``--render`` walks nothing and writes the Markdown again from the JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from bipedsym import _io, load_surrogate
from bipedsym.learn.neural_sim import MANIFEST, NeuralSimulator
from bipedsym.pipeline import neural_finetune as nf

#: The fields given as text (seed lists), the integers; the rest are numbers.
_SEEDS, _INTEGERS = ("walk_seeds", "check_seeds"), ("noise_rows", "epochs", "batch", "seed", "threads")


def _options(parser: argparse.ArgumentParser) -> list[str]:
    """One option per `FinetuneSettings` field (its default and rule in the help); their dest names."""
    defaults = nf.FinetuneSettings()
    for name in nf.FinetuneSettings.names():
        rule, unit, meaning = nf.FinetuneSettings.declared(name)
        parser.add_argument(f"--{name.replace('_', '-')}", default=None,
                            help=f"{rule.explain(unit, meaning)}; default {rule.show(getattr(defaults, name))}")
    return list(nf.FinetuneSettings.names())


def _value(name: str, text: str):
    """The command line's text as the field takes it: seeds as text, integers and numbers parsed."""
    if name in _SEEDS:
        return text
    kind, what = (int, "an integer") if name in _INTEGERS else (float, "a number")
    try:
        return kind(text)
    except ValueError:
        raise ValueError(f"--{name.replace('_', '-')} {text!r} is not {what}") from None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", type=Path, default=Path("results/neural_sim"),
                        help="the base neural simulator's folder (read only)")
    parser.add_argument("--out", type=Path, default=Path("results/neural_finetune"),
                        help="writes the tuned model's folder OUT, OUT.json and OUT.md (default "
                             "results/neural_finetune)")
    parser.add_argument("--render", action="store_true", help="walk nothing: write OUT.md again from OUT.json")
    names = _options(parser)
    args = parser.parse_args(argv)
    if args.render:
        result = json.loads(args.out.with_name(args.out.name + ".json").read_text())
        _io.write_bytes(args.out.with_name(args.out.name + ".md"), nf.markdown(result).encode())
        return 0
    try:
        settings = nf.FinetuneSettings(**{n: _value(n, getattr(args, n)) for n in names
                                          if getattr(args, n) is not None})
        if not (args.model / MANIFEST).is_file():
            raise ValueError(f"--model {args.model} holds no neural simulator (no {MANIFEST}); `make neural` "
                             "trains one")
        if args.out.resolve() == args.model.resolve():
            raise ValueError(f"--out {args.out} is the base model's folder: the tuned model goes beside it")
        model = load_surrogate(args.model)
        if not isinstance(model, NeuralSimulator):
            raise ValueError(f"--model {args.model} is not a neural simulator")
        nf.refuse_model_seeds(settings, model)
    except ValueError as exc:
        print(f"neural_finetune: {exc}", file=sys.stderr)
        return 2
    tuned, result = nf.run(model, settings, folder=args.model, log=lambda m: print(m, flush=True))
    for path in nf.write(args.out, tuned, result):
        print(f"wrote {path}")
    print(args.out.with_name(args.out.name + ".md").read_text(), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
