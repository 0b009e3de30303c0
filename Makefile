# The two set-up commands: `make train` (TD3-GPT on HalfCheetah-v4) and `make test`.
# Each creates the local virtual environment from requirements.txt when it is missing or stale.
VENV ?= .venv
PY := $(VENV)/bin/python
ARGS ?=

.PHONY: train test test-fast lint report maniskill

$(VENV)/.installed: requirements.txt
	python3 -m venv $(VENV)
	$(PY) -m pip install -r requirements.txt
	touch $@

train: $(VENV)/.installed
	$(PY) td3_gpt.py $(ARGS)

# tests write nothing into the tree: no bytecode, no pytest cache, runs in temporary folders
test: $(VENV)/.installed
	PYTHONDONTWRITEBYTECODE=1 $(PY) -m pytest tests -q -p no:cacheprovider

# the fast tier, for work on one file: every test but those that start a subprocess (the agents' end-to-end runs,
# sweeps, benchmarks), a few minutes; `make test` (and CI) run everything
test-fast: $(VENV)/.installed
	PYTHONDONTWRITEBYTECODE=1 $(PY) -m pytest tests -q -p no:cacheprovider --fast

# the formatter and the linter (ruff, configured in pyproject.toml): CI runs this before the tests; `ruff format .` fixes
# what the first reports
lint: $(VENV)/.installed
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/ruff check .

# figures and tables from a sweep's logs: make report ARGS="runs/sweeps/rq2_sharing --group-by sharing"
report: $(VENV)/.installed
	$(PY) -m results report $(ARGS)

# ManiSkill3 (optional, about 1.3 GB) into the same environment, and a CPU Vulkan device where no NVIDIA driver is
maniskill: $(VENV)/.installed
	bash scripts/install_maniskill.sh $(VENV)
