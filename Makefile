# Two commands on a fresh machine (Python 3.11 + the package registries):
#   make demo   # main job on the built-in synthetic world (PRESET=paper|quick|ci, DATA_ROOT=...)
#   make test   # the test suite
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
DATA_ROOT ?= $(CURDIR)/data
PRESET ?= paper
DAGSTER_HOME ?= $(CURDIR)/.dagster_home
export DATA_ROOT PRESET DAGSTER_HOME

.PHONY: install demo test ui lint bench clean-demo

$(BIN)/.installed: pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip setuptools wheel
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $@

# The web map's Leaflet (npm ci, vendored; nothing from a CDN at run time) and Debian's chromium for its browser test.
WEB := pipeline/serve/web
$(WEB)/vendor/.installed: $(WEB)/package-lock.json $(WEB)/install.sh
	bash $(WEB)/install.sh vendor

# Debian's redis-server for the celery scale-out tests (apt-get when root; without it they skip and say why).
install: $(BIN)/.installed $(WEB)/vendor/.installed
	@bash $(WEB)/install.sh chromium
	@command -v redis-server >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq redis-server >/dev/null; } || \
		echo "make install: the celery tests need redis-server (apt-get install -y redis-server); they skip without it" >&2

demo: install
	$(BIN)/python -m assets.run_pipeline --data-root "$(DATA_ROOT)" --preset "$(PRESET)" --dagster-home "$(DAGSTER_HOME)"

test: install
	$(BIN)/python -m pytest -q

ui: install
	mkdir -p "$(DAGSTER_HOME)" && touch "$(DAGSTER_HOME)/dagster.yaml"
	PATH="$(CURDIR)/$(BIN):$$PATH" $(BIN)/dagster dev

lint: install
	$(BIN)/ruff check pipeline assets resources tests bench

# Benches that read a lake you trained (--data-root DATA; docs/benchmarks.md): not run by `make bench`.
LAKE_BENCHES = bench/forecast_latency.py bench/envelope.py bench/gail_learning_curve.py bench/time_to_model.py

bench: install
	for f in $(filter-out $(LAKE_BENCHES),$(wildcard bench/*.py)); do echo "== $$f"; $(BIN)/python $$f || exit 1; done
	@echo "not run (each needs --data-root of a trained lake): $(LAKE_BENCHES)"

clean-demo:
	rm -rf "$(DATA_ROOT)/warehouse" "$(DAGSTER_HOME)"
