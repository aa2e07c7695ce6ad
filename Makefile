# One-command entry points. Each target creates .venv with only the system python3.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
# torch is pinned first: a bare "torch" requirement would pull a multi-GB CUDA build.
TORCH := torch==2.13.0

.PHONY: demo test lint venv clean

$(VENV)/.stamp-base: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q $(TORCH)
	$(PY) -m pip install -q -e ".[plot]"
	touch $@

$(VENV)/.stamp-dev: $(VENV)/.stamp-base
	$(PY) -m pip install -q -e ".[dev,plot,rl,export,urdf,tune,view,fast,collision]"
	touch $@

venv: $(VENV)/.stamp-base

demo: $(VENV)/.stamp-base
	$(VENV)/bin/robkinet demo

test: $(VENV)/.stamp-dev
	$(VENV)/bin/ruff check src tests benchmarks
	$(PY) -m pytest -q

lint: $(VENV)/.stamp-dev
	$(VENV)/bin/ruff check src tests benchmarks

clean:
	rm -rf $(VENV) runs

# the interactive page (docs/view.md): the Panda on http://127.0.0.1:8080, Ctrl-C stops it
.PHONY: view
$(VENV)/.stamp-view: $(VENV)/.stamp-base
	$(PY) -m pip install -q -e ".[urdf,view]"
	touch $@

view: $(VENV)/.stamp-view
	$(VENV)/bin/robkinet view --pretrained panda

# the battery Task 2 animation in the README (docs/img/battery_task2.gif, about 40 s)
.PHONY: gif
gif: $(VENV)/.stamp-base
	$(VENV)/bin/robkinet reproduce task2-gif --out docs/img
