# Each target does its own set-up: a fresh machine needs only python3 (>= 3.11) and make.
# .venv is made from the distribution's /usr/bin/python3 when that is 3.11 or newer and has venv, else
# from python3 on PATH; `make PYTHON=...` chooses. Debian's interpreter has libpython linked in and is
# built for speed, where a pyenv build calls into a shared libpython built without profile-guided
# optimisation: an agent used ~11 % less CPU on Debian's (docs/scale.md, session 23).
SYSTEM_PYTHON := /usr/bin/python3
ifeq ($(origin PYTHON),undefined)
PYTHON := $(shell $(SYSTEM_PYTHON) -c 'import sys, ensurepip, venv; sys.exit(sys.version_info < (3, 11))' \
	>/dev/null 2>&1 && echo $(SYSTEM_PYTHON) || echo python3)
endif
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install demo test lint bench clean system-deps

# MAVProxy (the tests' second standard ground station, beside MAVSDK) without its declared GUI and map
# dependencies (matplotlib, OpenCV, VTK: hundreds of MB): its console and the protocol modules the tests
# drive need only pymavlink and pyserial, which '.[test]' brings.
MAVPROXY := MAVProxy==1.8.75

$(STAMP): pyproject.toml Makefile
	$(PYTHON) -m venv --clear $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -e '.[test]'
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps '$(MAVPROXY)'
	touch $(STAMP)

install: $(STAMP)

# Debian packages the tests use: Chromium for the web view's browser test (driven by Playwright,
# which never downloads a browser of its own) and iproute2 for the multi-host network-namespace
# test. Installed when missing and when we may (root with apt-get); otherwise those tests skip.
SYSTEM_DEPS := chromium:/usr/bin/chromium iproute2:/usr/sbin/ip
system-deps:
	@missing=""; for d in $(SYSTEM_DEPS); do pkg=$${d%%:*}; bin=$${d#*:}; \
	  [ -x "$$bin" ] || missing="$$missing $$pkg"; done; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    echo "installing$$missing"; apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; \
	  else echo "not installing$$missing (needs root and apt-get): their tests will skip"; fi; \
	fi

demo: $(STAMP)
	$(VENV)/bin/heliform demo --run-dir runs/demo

lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m mypy

test: $(STAMP) system-deps lint
	$(PY) -m pytest -q -n 2 --dist loadgroup

bench: $(STAMP)
	for b in benchmarks/bench_*.py; do $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache
