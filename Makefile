# skill_mjx — the virtual environment is created and the package installed on first use.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
TASK   ?= pointmass-4goal
ARGS   ?=
CONFIG ?=
RESUME ?=
RUN    ?=
CKPT   ?=
METHOD ?= ours
DEVICES ?=
DEVICES_ARG = $(if $(DEVICES),devices=$(if $(filter all,$(DEVICES)),0,$(DEVICES)))
EXP    ?= experiments/sweep-pointmass-alpha.yaml

.PHONY: help install test pretrain transfer sweep video bench clean

# Tasks of your own (docs/adding-a-task.md): TASK_MODULES=my_tasks/reach.py (files or module names,
# ':'-separated) is imported by every command before it looks up TASK.
ifneq ($(TASK_MODULES),)
export SKILL_MJX_TASK_MODULES := $(TASK_MODULES)
endif

# JAX's persistent compile cache for the commands that train or evaluate (a second
# `make pretrain` of the same shapes skips most of its compile: 40 s -> 23 s for the default
# point-mass run on a 2-core CPU). Not for `make bench`, which times compiles.
# JAX_COMPILATION_CACHE_DIR= (empty) turns it off.
JAX_COMPILATION_CACHE_DIR ?= $(CURDIR)/.jax_cache
pretrain transfer sweep video plot eval explore: export JAX_COMPILATION_CACHE_DIR := $(JAX_COMPILATION_CACHE_DIR)

help:
	@echo "make pretrain TASK=<task|family> [CONFIG=file] [DEVICES=all|N] [TASK_MODULES=my_tasks/reach.py] [ARGS='key=value ...']"
	@echo "make transfer TASK=<family> CKPT=<run dir> [METHOD=ours|scratch|taskid|noinference]"
	@echo "make transfer TASK=<family> CKPT=<sweep dir> [POINTS=0,1,2] | METHOD=scratch SEEDS=0,1,2   (one vmapped transfer sweep)"
	@echo "make sweep EXP=experiments/<sweep>.yaml | RUN=<sweep dir> [ARGS='total_env_steps=N time_limit_s=S']   (go on with it)"
	@echo "make export RUN=<run or sweep dir> TO=<new dir>   (skills without replay, for CKPT=)"
	@echo "make test            CPU test suite"
	@echo "make fuzz            the fuzz tests with fresh random examples (make test draws fixed ones)"
	@echo "make test-profile    the suite from an empty compile cache, with each test's CPU-seconds"
	@echo "make video TASK=...  render a rollout to runs/videos/<task>.gif"

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

# One pytest worker per core (pytest-xdist); a test file stays on one worker, so its
# module fixtures (compiled arm envs, tiny pretrained runs) are built once. TEST_WORKERS=0: serial.
TEST_WORKERS ?= auto
XDIST = $(if $(filter 0,$(TEST_WORKERS)),,-n $(TEST_WORKERS) --dist loadfile)
test: $(STAMP)
	$(PY) -m pytest tests $(XDIST)

# The fuzz tests with fresh random examples each run (`make test` draws the same ones every run).
.PHONY: fuzz
fuzz: $(STAMP)
	HYPOTHESIS_PROFILE=explore $(PY) -m pytest tests/test_faults.py -k fuzz $(XDIST)

# The suite from an empty compile cache (as CI runs it), with the CPU-seconds of every test
# (tests/cpuprof.py): per file and the largest tests, printed at the end.
.PHONY: test-profile
test-profile: $(STAMP)
	cache=$$(mktemp -d) && JAX_COMPILATION_CACHE_DIR=$$cache PYTHONPATH=tests $(PY) -m pytest tests -p cpuprof $(XDIST); \
	  rc=$$?; rm -rf $$cache; exit $$rc

pretrain: $(STAMP)
	$(PY) -m skill_mjx pretrain --task $(TASK) $(if $(CONFIG),--config $(CONFIG)) $(if $(RESUME),--resume) $(if $(RUN),--run $(RUN)) $(DEVICES_ARG) $(ARGS)

transfer: $(STAMP)
	$(PY) -m skill_mjx transfer --task $(TASK) --method $(METHOD) $(if $(CKPT),--ckpt $(CKPT)) $(if $(POINTS),--points $(POINTS)) $(if $(SEEDS),--seeds $(SEEDS)) $(if $(CONFIG),--config $(CONFIG)) $(ARGS)

# RUN=<sweep dir>: go on with that sweep from its points' checkpoints (ARGS='total_env_steps=... time_limit_s=...')
sweep: $(STAMP)
	$(PY) -m skill_mjx sweep $(if $(RUN),--resume $(RUN) $(ARGS),--exp $(EXP))

# a pretraining run's (or sweep's) networks without its replay: a small folder that CKPT= accepts
.PHONY: export
export: $(STAMP)
	$(PY) -m skill_mjx export --run $(RUN) --to $(TO) $(if $(STEP),--step $(STEP))

video: $(STAMP)
	mkdir -p runs/videos
	$(PY) -m skill_mjx.render --task $(TASK) --out runs/videos/$(TASK).gif $(ARGS)

clean:
	rm -rf $(VENV) .jax_cache

.PHONY: plot
plot: $(STAMP)
	$(PY) -m skill_mjx.plots --run $(RUN) $(ARGS)

bench: $(STAMP)
	$(PY) bench/bench.py $(ARGS)

# TASK has a default above; pass --task only when it is given (make eval RUN=... TASK=...)
TASK_GIVEN = $(filter-out default file,$(origin TASK))

.PHONY: eval explore
eval: $(STAMP)
	$(PY) -m skill_mjx.evaluate_cli --run $(RUN) $(if $(TASK_GIVEN),--task $(TASK)) $(ARGS)

explore: $(STAMP)
	$(PY) -m skill_mjx.explore --run $(RUN) $(if $(TASK_GIVEN),--task $(TASK)) $(ARGS)

.PHONY: soak
soak: $(STAMP)
	$(PY) tests/soak.py $(ARGS)
