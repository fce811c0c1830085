# The two commands of README.md: `make demo` (set up, run the main job) and `make test`.
VENV := .venv
PY := $(VENV)/bin/python

.PHONY: setup demo test bench up down status clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml deploy/setup.sh
	bash deploy/setup.sh

demo: setup
	$(VENV)/bin/handover demo

test: setup
	$(PY) -m pytest -q

bench: setup
	$(PY) -m bench

up: setup
	$(VENV)/bin/handover up

down:
	$(VENV)/bin/handover down

status:
	$(VENV)/bin/handover status

clean:
	rm -rf var bench/results .pytest_cache
