# bipedsym: every target wraps the `bipedsym` command line or a script; see README.md.
VENV   ?= .venv
PY     := $(VENV)/bin/python
export PYTHONHASHSEED := 0

.PHONY: install test test-lowest test-load lint derive derive-check dataset robustness train neural neural-design neural-finetune ocp bench export-numbers paper docs clean

install:            ## create .venv and install bipedsym with every extra and the checkout's tools (torch pinned to CPU)
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -c constraints.txt -e ".[all]" --group dev

test:               ## lint, type-check, check generated/ is current, run the test suite, build the docs strictly
	$(PY) -m ruff check .
	$(PY) -m mypy bipedsym
	$(PY) -m pytest -q
	$(PY) -m mkdocs build --strict --site-dir build/site  # not --quiet: it hides the warnings that strict mode fails on

# test-lowest: a fresh venv in build/lowest with every floor of pyproject.toml as `==` (setuptools, the core
# dependencies, the plots and cluster extras), the wheel built from the sdist and installed, a smoke test run from
# outside the checkout (walk, dataset, figures, the paper networks, ocp, a Dask sweep): scripts/lowest_versions.py.
# The train extra's torch>=2.2 is the one floor NOT tested: PyPI has only multi-GB CUDA torch wheels and the CPU
# ones (download.pytorch.org) are out of reach, so no torch is installed there (nor scipy, threadpoolctl).
test-lowest:        ## install the lowest allowed versions (not torch) in build/lowest and smoke-test them
	$(PY) scripts/lowest_versions.py

test-load:          ## the suite three times beside a CPU-bound process, from a shell that ignores SIGINT
	bash scripts/suite_under_load.sh 3

derive:             ## derive the equations, cross-check Appendix A, write generated/
	$(PY) -m derive

derive-check:       ## fail if generated/ differs from what derive writes today
	$(PY) -m derive --check

dataset:            ## the paper's 60 s walk -> data/walk.npz, data/walk.json, results/figures/
	$(VENV)/bin/bipedsym dataset --out data/walk.npz --figures results/figures

robustness:         ## walking success rate against final roughness, 50 seeds -> results/robustness.{json,md}, figure
	$(VENV)/bin/bipedsym robustness --seeds 0-49 --amplitudes-cm 1,1.5,2,2.5,3,4 --figure results/figures/robustness.png

data/walk.npz:
	$(MAKE) dataset

train: data/walk.npz  ## seven networks by LM -> results/metrics.json, table1.md, predictions.npz, models/, figures/
	$(VENV)/bin/bipedsym train --data data/walk.npz --out-dir results

# the causal state model, a baseline of the judgement, is made by `make train` (not by `bipedsym neural`)
results/state_model_causal/state_model.json:
	@echo "make neural: results/state_model_causal (the causal state model, a baseline of the judgement) is missing; run \`make train\` first" >&2; exit 1

neural: results/state_model_causal/state_model.json  ## the neural simulator: train, judge in closed loop on unseen ground -> results/neural_sim/, .json, .md
	$(VENV)/bin/bipedsym neural --out results/neural_sim --identified results/identified.json --causal-model results/state_model_causal

neural-design:      ## speed and k0 chosen in the neural simulator, checked in the physics -> results/neural_design.{json,md}
	$(PY) scripts/neural_design.py --model results/neural_sim --out results/neural_design

neural-finetune:    ## the neural simulator fine-tuned on a walk of a heavier torso -> results/neural_finetune/, .{json,md}
	$(PY) scripts/neural_finetune.py --model results/neural_sim --out results/neural_finetune

ocp:                ## optimise a periodic step with IPOPT -> results/gait.{npz,json}, figures
	$(VENV)/bin/bipedsym ocp --out results/gait.npz --figures results/figures

bench: data/walk.npz  ## simulation speed against MuJoCo, training speed -> results/bench.{json,md}
	$(VENV)/bin/bipedsym bench

export-numbers:     ## MuJoCo against bipedsym and the exports' ONNX checks -> results/export_numbers.{json,md}
	$(PY) scripts/export_numbers.py

paper: dataset train ocp  ## the whole paper pipeline end to end

docs:               ## the documentation site (docs/, mkdocs.yml) -> build/site; `$(PY) -m mkdocs serve` to browse
	$(PY) -m mkdocs build --strict --site-dir build/site

clean:
	rm -rf .pytest_cache .ruff_cache .hypothesis build *.egg-info
