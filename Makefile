# Two entry points: `make demo` and `make test`. Both first install the system packages they
# need (system-packages.txt: with apt-get as root, otherwise they print the command and stop),
# then create .venv and install on first use.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test bench venv clean system-packages-demo system-packages-test

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -c constraints.txt -e '.[dev]'
	touch $(STAMP)

system-packages-demo:
	@PYTHON=$(PYTHON) sh scripts/system-packages.sh demo

system-packages-test:
	@PYTHON=$(PYTHON) sh scripts/system-packages.sh test

venv: $(STAMP)

# The system packages come first (listed before the venv): a missing one stops make before
# the minutes of pip install.
demo: system-packages-demo $(STAMP)
	$(VENV)/bin/kiip demo

test: system-packages-test $(STAMP)
	$(PY) -m pytest -q

bench: system-packages-demo $(STAMP)
	$(PY) -m benchmarks.pipeline

clean:
	rm -rf $(VENV) .pytest_cache
