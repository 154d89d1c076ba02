# Set-up and the two commands of the README. Every target creates .venv/ when it is missing,
# installs torch first (the CPU build on this machine's disk) and is safe to run twice.
VENV    ?= .venv
PY      := $(VENV)/bin/python
STAMP   := $(VENV)/.xcontrol-installed
TORCH   ?= torch==2.13.0

.PHONY: demo test install clean-venv

$(PY):
	python3 -m venv $(VENV)

$(STAMP): pyproject.toml setup.py | $(PY)
	$(PY) -m pip install --quiet --disable-pip-version-check $(TORCH)
	$(PY) -m pip install --quiet --disable-pip-version-check -e ".[all]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/xcontrol up --config configs/demo.yaml --mock --duration 10

test: $(STAMP)
	$(VENV)/bin/ruff check xcontrol drivers calibration configs tests sim_tests
	$(PY) -m pytest -q -p no:cacheprovider

clean-venv:
	rm -rf $(VENV)
