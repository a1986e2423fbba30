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
	$(BIN)/payload-app sitl run --duration 150 --inflight-refit 20 --post-flight-calibration --out out/

lint: $(STAMP)
	$(BIN)/ruff check payload_app sitl tests
	$(BIN)/mypy

# MAVProxy (a second real ground station in tests/sitl/test_mavproxy.py) lives in its own venv: its
# metadata asks for opencv-python, which clashes with the main venv's opencv-python-headless. `make test`
# builds it when missing (about 20 s: the pinned, console-less set in requirements-mavproxy.txt, --no-deps)
# and stamps it. Without the package index the build leaves .build-failed with pip's error, the test
# skips with that reason and `make test` goes on.
MAVPROXY_VENV  := .venv-mavproxy
MAVPROXY_STAMP := $(MAVPROXY_VENV)/.installed
mavproxy: $(MAVPROXY_STAMP)
$(MAVPROXY_STAMP): requirements-mavproxy.txt
	@mkdir -p $(MAVPROXY_VENV) && rm -f $(MAVPROXY_VENV)/.build-failed
	@if { test -x $(MAVPROXY_VENV)/bin/python || $(PYTHON) -m venv $(MAVPROXY_VENV); } > $(MAVPROXY_VENV)/build.log 2>&1 \
	  && $(MAVPROXY_VENV)/bin/python -m pip install -q --no-deps --retries 1 --timeout 20 \
	       -r requirements-mavproxy.txt >> $(MAVPROXY_VENV)/build.log 2>&1; then touch $@; \
	else { echo "building $(MAVPROXY_VENV) failed (no access to the package index?):"; \
	       grep -v 'is ignored' $(MAVPROXY_VENV)/build.log | tail -n 3; } > $(MAVPROXY_VENV)/.build-failed; \
	     echo "note: $(MAVPROXY_VENV) not built, its test will be skipped (see $(MAVPROXY_VENV)/.build-failed)"; fi

# The whole suite (about 7 min on 2 quiet cores, 13 on a machine 5x slower); test-fast leaves out
# the slow end-to-end runs. The missions (tests/e2e, tests/system) run one at a time on one worker
# (tests/conftest.py). The 25 longest tests are listed at the end, to see where time goes.
test: lint system-deps mavproxy
	$(BIN)/python -m pytest -n 2 --dist loadgroup --durations=25 $(PYTEST_ARGS)

test-fast: lint mavproxy
	$(BIN)/python -m pytest -n 2 --dist loadgroup -m "not slow" $(PYTEST_ARGS)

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
	rm -rf $(VENV) $(MAVPROXY_VENV) out .pytest_cache .mypy_cache .ruff_cache
