# skill_mjx — the virtual environment is created and the package installed on first use.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
TASK   ?= pointmass-4goal
ARGS   ?=
CONFIG ?=

.PHONY: help install test test-fast pretrain video bench clean

help:
	@echo "make pretrain TASK=<task|family> [CONFIG=file] [ARGS='key=value ...']"
	@echo "make test            CPU test suite"
	@echo "make video TASK=...  render a rollout to runs/videos/<task>.gif"

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(PY) -m pytest tests

pretrain: $(STAMP)
	$(PY) -m skill_mjx pretrain --task $(TASK) $(if $(CONFIG),--config $(CONFIG)) $(ARGS)

video: $(STAMP)
	mkdir -p runs/videos
	$(PY) -m skill_mjx.render --task $(TASK) --out runs/videos/$(TASK).gif $(ARGS)

clean:
	rm -rf $(VENV) .jax_cache
