# Set-up is two commands: `make demo` and `make test`. Both create .venv when missing.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
PYTEST_ARGS ?=

.PHONY: demo test test-fast lint system-deps mavproxy bench install clean

$(STAMP): pyproject.toml requirements-nodeps.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	$(BIN)/python -m pip install -q --no-deps -r requirements-nodeps.txt
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/payload-app sitl run --duration 150 --out out/

lint: $(STAMP)
	$(BIN)/ruff check payload_app sitl tests
	$(BIN)/mypy

# MAVProxy (a second real ground station in tests) lives in its own venv: it depends on OpenCV
# builds that clash with the main venv's opencv-python-headless. The test skips without it; `make mavproxy`
# builds it (minutes: MAVProxy pulls large GUI dependencies), so `make test` does not.
MAVPROXY_VENV := .venv-mavproxy
mavproxy: $(MAVPROXY_VENV)/bin/mavproxy.py
$(MAVPROXY_VENV)/bin/mavproxy.py:
	test -x $(MAVPROXY_VENV)/bin/python || $(PYTHON) -m venv $(MAVPROXY_VENV)
	$(MAVPROXY_VENV)/bin/python -m pip install -q MAVProxy || echo "note: MAVProxy venv not built; its test will be skipped"

# The whole suite (about 7 min on 2 quiet cores); test-fast leaves out the slow end-to-end runs.
test: lint system-deps
	$(BIN)/python -m pytest -n 2 $(PYTEST_ARGS)

test-fast: lint
	$(BIN)/python -m pytest -n 2 -m "not slow" $(PYTEST_ARGS)

# The systemd system test boots the unit under systemd-nspawn (Debian: systemd-container).
# Installed when we are root on a Debian-like machine; elsewhere that test skips with the reason.
system-deps:
	@command -v systemd-nspawn >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 \
	  && (apt-get install -y -qq systemd-container >/dev/null 2>&1 || \
	      { apt-get update -qq >/dev/null 2>&1 && apt-get install -y -qq systemd-container >/dev/null 2>&1; }) \
	  || echo "note: systemd-nspawn unavailable; the systemd system test will be skipped"; }

bench: $(STAMP)
	for t in mavlink track sensors detector pipeline; do $(BIN)/payload-app bench $$t || exit 1; done

install: $(STAMP)
	$(BIN)/payload-app install-units

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache
