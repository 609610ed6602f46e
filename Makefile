# Every target creates the virtual environment itself; nothing is installed by hand.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: demo test test-vcan bench lint clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test,dev,mf4]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/dualarm-hil run --scenario paper-joint-4kg --out runs/demo

test: $(STAMP)
	$(PY) -m pytest -q

# The socketcan tests on a real kernel vcan0: directly, or inside a VM where the kernel has no CAN.
test-vcan: $(STAMP)
	$(PY) -m devtools.vcan_vm

bench: $(STAMP)
	$(PY) -m bench

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy

clean:
	rm -rf $(VENV) build *.egg-info
