# Every target brings .venv up to date by itself, so on a fresh machine `make demo` and
# `make test` are the whole set-up.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test bench lint clean

# The MQTT tests start a real mosquitto broker; it is installed here if absent (root, as in CI).
# The service tests check the unit with systemd-analyze, installed likewise. The KRNX tests
# compile a fake libkrnx and a layout probe against the vendor's krnx.h with gcc, likewise. The
# Optuna test starts a real PostgreSQL server (Debian's package, binaries in /usr/lib/postgresql).
# The report test opens the HTML report in Debian's headless chromium (Playwright drives the
# system browser; `playwright install` is never run).
$(STAMP): pyproject.toml
	@command -v cc >/dev/null || command -v gcc >/dev/null || \
		(apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq gcc libc6-dev >/dev/null)
	@command -v mosquitto >/dev/null || test -x /usr/sbin/mosquitto || \
		(apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mosquitto >/dev/null)
	@command -v systemd-analyze >/dev/null || \
		(apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq systemd >/dev/null)
	@ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1 || \
		(apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq postgresql >/dev/null)
	@test -x /usr/bin/chromium && test -x /usr/bin/chromedriver || \
		(apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver >/dev/null)
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,train]'
	touch $@

demo: $(STAMP)
	$(VENV)/bin/labd demo

test: $(STAMP) lint
	$(PY) -m pytest -q --durations=15

bench: $(STAMP)
	$(PY) benchmarks/run_all.py

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis
