# Two commands do all the set-up on a fresh machine: `make test` and `make demo`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: test demo install lint bench clean-venv

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip

# torch is pinned here, not in pyproject: that CPU wheel is on the machine, and an unpinned torch pulls a CUDA build.
$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install torch==2.13.0
	$(PY) -m pip install -e ".[zoo,plots,dev,dmc,cluster]"
	touch $(STAMP)

install: $(STAMP)

# The main job: train DVMPC (dense reward, tau = 0.6, TDMPC roll-outs) with the progress bar and TensorBoard logs in
# runs/, compare naive / expert / tdmpc / dmpc on the evaluation paths, write PNGs to demo_out/.
demo: $(STAMP)
	$(PY) benchmarks/demo.py --logdir runs --out demo_out

# The benchmarks (each prints a table and writes benchmarks/results/<name>.json).
bench: $(STAMP)
	$(PY) benchmarks/mpc_speed.py
	$(PY) benchmarks/classic_tracking.py
	$(PY) benchmarks/learning.py target1

test: $(STAMP)
	$(PY) -m pytest -m "not slow" -q

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean-venv:
	rm -rf $(VENV)
