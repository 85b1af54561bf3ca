# The two commands of the README's quick start:
#   make demo   install into .venv and run the main job
#   make test   install into .venv (if needed) and run the test suite
SHELL  := /bin/bash
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test test-all bench install system-deps local-services screenshots clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet --no-compile -e '.[all]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/gearwatch demo

# What the browser test needs beyond Python: Debian's chromium and chromium-driver (apt-get, when
# absent and a package manager is there) and axe-core from the npm registry (pinned, into build/);
# the notification tests' MQTT broker, Debian's mosquitto (started by tests/service/conftest.py).
AXE_VERSION := 4.14.1
system-deps:
	@if ! command -v chromium >/dev/null 2>&1 || ! command -v chromedriver >/dev/null 2>&1; then \
	  if command -v apt-get >/dev/null 2>&1; then \
	    SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	    $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq chromium chromium-driver \
	      || echo "warning: chromium could not be installed; the browser test will skip"; \
	  else echo "warning: no apt-get; the browser test will skip"; fi; \
	fi
	@if ! command -v mosquitto >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1; then \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq mosquitto \
	    || echo "warning: mosquitto could not be installed; the MQTT tests will skip"; \
	fi
	@if [ ! -f build/npm/node_modules/axe-core/axe.min.js ]; then \
	  if command -v npm >/dev/null 2>&1; then \
	    mkdir -p build/npm && npm install --silent --no-audit --no-fund --prefix build/npm axe-core@$(AXE_VERSION) \
	      || echo "warning: axe-core could not be installed; the browser test will skip"; \
	  else echo "warning: no npm; the browser test will skip"; fi; \
	fi

# The machine's PostgreSQL, Redis, RabbitMQ and Mosquitto on 127.0.0.1, each started (with the
# command its Debian package installs) when nothing answers on its port and it is installed; a test
# whose server is still absent skips, saying so.
answers = (exec 3<>/dev/tcp/127.0.0.1/$(1)) 2>/dev/null
local-services:
	@$(call answers,5432) || { ls /etc/postgresql >/dev/null 2>&1 && \
	  pg_ctlcluster --skip-systemctl-redirect $$(ls /etc/postgresql | head -1) main start || true; }
	@$(call answers,6379) || { command -v redis-server >/dev/null && redis-server --daemonize yes --bind 127.0.0.1 \
	  --port 6379 --save "" --appendonly no --dir /tmp >/dev/null || true; }
	@$(call answers,5672) || { command -v rabbitmq-server >/dev/null && rabbitmq-server -detached >/dev/null 2>&1 && \
	  for i in $$(seq 60); do $(call answers,5672) && break; sleep 1; done || true; }
	@$(call answers,1883) || { command -v mosquitto >/dev/null && mosquitto -d || true; }

# Tests run in parallel, one worker per core (pytest-xdist; each test has its own folder, database,
# ports and broker namespace, and the twin curves are shared through a cache keyed by their inputs).
TEST_WORKERS ?= auto
XDIST := -n $(TEST_WORKERS) --dist worksteal

# Fast subset plus every test that guards a contract (marked `contract`, slow or not); then the
# service's database tests again on PostgreSQL (skipped, saying so, where no server answers).
PG_TESTS := tests/service/test_api_assets.py tests/service/test_api_records.py tests/service/test_api_dashboard.py \
            tests/service/test_reports_scheduler.py tests/service/test_service_flow.py tests/service/test_outbox.py \
            tests/service/test_dedupe.py
test: $(STAMP) system-deps local-services
	$(BIN)/python -m pytest -q $(XDIST) -m "not slow or contract"
	GEARWATCH_TEST_DATABASE=postgresql $(BIN)/python -m pytest -q $(XDIST) -m "not slow or contract" -k "not demo" $(PG_TESTS)

# The API and worker suites again with the raw files in S3 (moto's S3 server, started by the tests:
# tests/service/s3.py); `make test` runs the S3 smoke test of tests/service/test_blob_store.py.
S3_TESTS := tests/service/test_api_assets.py tests/service/test_api_records.py tests/service/test_api_dashboard.py \
            tests/service/test_service_flow.py tests/service/test_dedupe.py tests/service/test_retention.py \
            tests/service/test_queue.py
test-all: $(STAMP) system-deps local-services
	$(BIN)/python -m pytest -q $(XDIST)
	GEARWATCH_TEST_DATABASE=postgresql $(BIN)/python -m pytest -q $(XDIST) $(PG_TESTS)
	GEARWATCH_TEST_BLOB_STORE=s3 $(BIN)/python -m pytest -q $(XDIST) $(S3_TESTS)

# Every page at 1280 and 390 px and each page of a report's PDF as PNG, for a reviewer to look at
# (build/screenshots/, not committed): the browser test, writing there.
screenshots: $(STAMP) system-deps
	rm -rf build/screenshots && mkdir -p build/screenshots
	GEARWATCH_SCREENSHOTS=$(CURDIR)/build/screenshots $(BIN)/python -m pytest -q -p no:cacheprovider tests/service/test_browser.py
	@ls build/screenshots

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_wear.py
	$(BIN)/python benchmarks/bench_stiffness.py
	$(BIN)/python benchmarks/bench_dynamics.py
	$(BIN)/python benchmarks/bench_dsp.py
	$(BIN)/python benchmarks/bench_closed_loop.py
	$(BIN)/python benchmarks/bench_service.py
	$(BIN)/python benchmarks/bench_reports.py
	$(BIN)/python benchmarks/bench_alarms.py --baseline-rev main

clean:
	rm -rf $(VENV) build *.egg-info
