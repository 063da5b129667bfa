# `make run` and `make test` are the two commands a fresh machine needs.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
SOURCES := $(shell find hybrid_force_control sim_node config resource -type f -not -name '*.pyc') setup.py setup.cfg package.xml

.PHONY: run test bench reference-bags clean

$(STAMP): $(SOURCES)
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check ".[test]" 2>&1 | grep -v "is ignored" || true
	$(PY) -c "import rclpy, hybrid_force_control"
	touch $@

# The graph runs on this machine only, so discovery stays on localhost (fast, and private).
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST

run: $(STAMP)
	$(VENV)/bin/hfc run config/paper_pd.yaml --bag bags/paper_pd --overwrite
	$(VENV)/bin/hfc run config/paper_rbfln_hji.yaml --bag bags/paper_rbfln_hji --overwrite
	$(VENV)/bin/hfc report bags/paper_pd bags/paper_rbfln_hji --out bags/report

test: $(STAMP)
	$(VENV)/bin/pytest -q test

# Re-record the golden bags on purpose, after a change that is meant to alter the closed loop.
reference-bags: $(STAMP)
	$(VENV)/bin/hfc run config/paper_pd.yaml --bag bags/reference/paper_pd --overwrite
	$(VENV)/bin/hfc run config/paper_rbfln_hji.yaml --bag bags/reference/paper_rbfln_hji --overwrite

bench: $(STAMP)
	$(PY) benchmarks/suite.py --update-readme

clean:
	rm -rf $(VENV) build *.egg-info
