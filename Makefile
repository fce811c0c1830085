# The two commands of README.md: `make demo` (set up, run the main job) and `make test`.
VENV := .venv
PY := $(VENV)/bin/python

.PHONY: setup demo test bench study up down status clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml deploy/setup.sh
	bash deploy/setup.sh

demo: setup
	$(VENV)/bin/handover demo

test: setup
	$(PY) -m pytest -q

bench: setup
	$(PY) -m bench

study: setup  # the paper's case study (15 x 6 x 11) on all cores: var/study/report.md
	$(VENV)/bin/handover study --out var/study

up: setup
	$(VENV)/bin/handover up

down:
	$(VENV)/bin/handover down

status:
	$(VENV)/bin/handover status

clean:
	rm -rf var bench/results .pytest_cache
