# Two entry points for a fresh machine: `make demo` (the main job) and `make test`.
# Both create .venv and install the package with every extra the first time.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp

.PHONY: install demo test bench

# torch/torchvision are pinned first: 2.14.1 + 0.29.1 install from this machine's local wheels
# (open_clip needs torchvision, and the 2.13 CPU build cannot load PyPI's torchvision).
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet "torch==2.14.1" "torchvision==0.29.1"
	$(BIN)/pip install --quiet -e ".[all,test]"
	# rl-baselines3-zoo (docs/zoo.md) without its hub extra's moviepy, which would downgrade pillow.
	$(BIN)/pip install --quiet "optuna>=3,<6" "pytablewriter>=1,<2" "shimmy>=1,<3" "wasabi>=1,<2"
	$(BIN)/pip install --quiet --no-deps "rl_zoo3>=2.4,<3" "sb3-team-hf-integration>=3,<4"
	# bullet-safety-gym pins gymnasium 0.28, but 1.4.x runs under gymnasium 1.4 (BulletSafetyGymAdapter).
	$(BIN)/pip install --quiet --no-deps "bullet-safety-gym>=1.4,<1.5"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/vlmsafe demo

# The whole suite in two runs: the tests marked serial (process kills and timings that need the
# machine to themselves) alone, then the rest on one pytest-xdist worker per core (tests/conftest.py
# says how the work is shared). pytest exits 5 when it collected no test: a broken suite, not a pass.
TEST_WORKERS ?= auto
test: $(STAMP)
	@echo "== tests marked serial, alone"; \
	MUJOCO_GL=egl $(BIN)/python -m pytest -m serial; serial=$$?; \
	echo "== every other test, on $(TEST_WORKERS) xdist workers"; \
	MUJOCO_GL=egl $(BIN)/python -m pytest -m "not serial" -n $(TEST_WORKERS) --dist loadgroup; rest=$$?; \
	for rc in $$serial $$rest; do \
	  if [ $$rc -eq 5 ]; then echo "pytest collected no tests"; exit 1; fi; \
	  if [ $$rc -ne 0 ]; then exit $$rc; fi; \
	done

# Benchmarks print ratios measured side by side in one run; they are not tests.
bench: $(STAMP)
	$(BIN)/python benchmarks/bench_scoring.py --quick
	$(BIN)/python benchmarks/bench_vec_scoring.py --quick
	$(BIN)/python benchmarks/bench_scorer_service.py --quick
	MUJOCO_GL=egl $(BIN)/python benchmarks/bench_envs.py
	$(BIN)/python benchmarks/bench_overhead.py --quick
	MUJOCO_GL=egl $(BIN)/python benchmarks/bench_render.py --quick
	MUJOCO_GL=egl $(BIN)/python benchmarks/bench_training.py --quick
	MUJOCO_GL=egl $(BIN)/python benchmarks/bench_algorithms.py --quick
	$(BIN)/python benchmarks/bench_vlm_scorers.py --quick
	MUJOCO_GL=egl $(BIN)/python benchmarks/bench_reference_tasks.py --steps-per-epoch 2048 --epochs 1 --max-seconds 30
