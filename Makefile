# adaptarm: two commands for a person (`make demo`, `make test`), a few more for developers.
# Works on a fresh Debian machine that has only python3 (3.11) and make; CI runs `make test` as root.
#
#   make demo        build the venv, check Mesa EGL, sort the default scenario into runs/demo
#   make test        lint (ruff, mypy), pytest (without the `expensive` marker), docs
#   make lint | docs | docs-serve | sysdeps | venv | lock | clean | distclean

SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := help
.DELETE_ON_ERROR:

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.stamp
# Strict editable mode installs a link tree under build/ instead of an import hook, so mypy and
# every other static tool see the package-dir mapping (adaptarm.models -> models/, ...).
EDITABLE := --config-settings editable_mode=strict
# Headless rendering on the CPU (Mesa's software rasteriser); set MUJOCO_GL to override.
export MUJOCO_GL ?= egl

# Debian packages for headless EGL rendering.
SYSDEPS := libegl1 libgl1-mesa-dri libegl-mesa0
APT_INSTALL := apt-get update && apt-get install -y --no-install-recommends

DOCS_OUT := docs/_build/html

.PHONY: help demo test lint pytest docs docs-serve sysdeps venv links lock clean distclean

help:
	@sed -n '1,7p' Makefile | sed 's/^# \{0,1\}//'

# --- set-up -------------------------------------------------------------------------------------

# Run a shell command as root: directly, through sudo, or not at all (print it and fail).
as_root = if [ "$$(id -u)" -eq 0 ]; then $(1); elif command -v sudo >/dev/null 2>&1; then sudo sh -c '$(1)'; else echo "error: not root and no sudo; as root, run: $(1)" >&2; exit 1; fi

sysdeps:
	@have_egl() { \
	  { ldconfig -p 2>/dev/null || /sbin/ldconfig -p; } | grep 'libEGL.so.1 ' >/dev/null || return 1; \
	  if command -v dpkg >/dev/null 2>&1; then dpkg -s $(SYSDEPS) >/dev/null 2>&1; \
	  else { ldconfig -p 2>/dev/null || /sbin/ldconfig -p; } | grep 'libEGL_mesa.so.0 ' >/dev/null; fi; \
	}; \
	if have_egl; then exit 0; fi; \
	if ! command -v apt-get >/dev/null 2>&1; then \
	  echo "error: Mesa EGL (libEGL.so.1 + Mesa's DRI driver) is missing and apt-get is not" \
	       "available; install your system's equivalent of: $(SYSDEPS)" >&2; exit 1; \
	fi; \
	echo "Mesa EGL for headless rendering is missing; installing: $(SYSDEPS)"; \
	$(call as_root,$(APT_INSTALL) $(SYSDEPS)); \
	have_egl || { echo "error: Mesa EGL still missing after: $(APT_INSTALL) $(SYSDEPS)" >&2; exit 1; }

venv: $(STAMP)

# The full install runs when pyproject.toml or requirements.lock changes; otherwise it is a no-op.
$(STAMP): pyproject.toml requirements.lock
	@if ! $(BIN)/python -c '' 2>/dev/null; then \
	  rm -rf $(VENV); \
	  echo "Creating $(VENV) with $$($(PYTHON) --version)"; \
	  if ! $(PYTHON) -m venv $(VENV); then \
	    rm -rf $(VENV); \
	    command -v apt-get >/dev/null 2>&1 || { echo "error: '$(PYTHON) -m venv' failed" >&2; exit 1; }; \
	    echo "'$(PYTHON) -m venv' failed; installing Debian's python3-venv"; \
	    $(call as_root,$(APT_INSTALL) python3-venv); \
	    $(PYTHON) -m venv $(VENV); \
	  fi; \
	fi
	$(BIN)/python -m pip install -q -c requirements.lock --upgrade pip setuptools wheel
	$(BIN)/python -m pip install -q --no-build-isolation -c requirements.lock -e '.[dev]' $(EDITABLE)
	@touch $@

# Strict editable mode does not see module files added after the install, so every target that
# runs code re-links the package first (a few seconds, no downloads).
# Its setuptools warnings are shown only when it fails.
links: $(STAMP)
	@out=$$($(BIN)/python -m pip install -q --no-deps --no-build-isolation -e . $(EDITABLE) 2>&1) \
	  || { printf '%s\n' "$$out" >&2; echo "error: re-linking the editable install failed" >&2; exit 1; }

# Exact pins of the venv as it is now (after `make venv` or a `pip install -U something`).
lock:
	@test -x $(BIN)/pip || { echo "error: no $(VENV); run 'make venv' first" >&2; exit 1; }
	@{ if [ -f requirements.lock ]; then sed -n '/^#/p;/^#/!q' requirements.lock; fi; \
	  $(BIN)/pip freeze --all --exclude-editable | grep -v '^adaptarm==' \
	    | sed -E 's/^(torch==[^+]+)\+.*/\1/'; } > requirements.lock.tmp
	@mv requirements.lock.tmp requirements.lock
	@touch $(STAMP)
	@echo "requirements.lock: $$(grep -vc '^#' requirements.lock) pins"

# --- the two commands ---------------------------------------------------------------------------

demo: sysdeps links
	$(BIN)/adaptarm run --scenario default --episodes 1 --seed 0 --out runs/demo
	@echo "Demo report: $(CURDIR)/runs/demo/report.html"

test: sysdeps links
	$(run_checks)

# --- pieces -------------------------------------------------------------------------------------

lint: links
	$(run_lint)

pytest: sysdeps links
	$(run_pytest)

docs: sysdeps links
	$(run_docs)

# mypy reads the package through the editable link tree under build/ (the package root is core/,
# so nothing in the working directory shadows it); this filter turns link-tree paths in its
# messages back into the real source paths.
REAL_PATHS = $(BIN)/python -I -c $$'import os, sys\nfor line in sys.stdin:\n    path, sep, rest = line.partition(":")\n    if sep and os.path.islink(path):\n        line = os.path.relpath(os.path.realpath(path)) + sep + rest\n    sys.stdout.write(line)'

# Each check's command, shared by its own target and by `make test`.
RUFF_CHECK = $(BIN)/ruff check .
RUFF_FORMAT = $(BIN)/ruff format --check .
MYPY = $(BIN)/mypy | $(REAL_PATHS)
# The test files are shared out to PYTEST_WORKERS processes (pytest-xdist), each file whole in
# one of them and in the order tests/conftest.py gives (slowest first), so a module's fixtures
# are built once: on the 2-core machine 18.5 → 10.5 min.
PYTEST_WORKERS ?= 2
PYTEST = $(BIN)/pytest -n $(PYTEST_WORKERS) --dist loadfile --no-loadscope-reorder
# pytest exits 5 when it collected no test: that is a failure here too.
NO_TESTS = [ $$rc -ne 5 ] || echo "error: pytest collected no tests" >&2
# The gallery's examples write their runs with tempfile.mkdtemp (for the reader to open); in a
# build they go to a folder of the build's own, emptied by each build, not to /tmp.
DOCS_TMP := docs/_build/tmp
SPHINX = rm -rf $(DOCS_TMP) && mkdir -p $(DOCS_TMP) && \
	TMPDIR=$(CURDIR)/$(DOCS_TMP) $(BIN)/sphinx-build -W --keep-going -q -b html docs $(DOCS_OUT)
DOCS_DONE = echo "Docs: $(CURDIR)/$(DOCS_OUT)/index.html"

define run_lint
$(RUFF_CHECK)
$(RUFF_FORMAT)
$(MYPY)
endef

define run_pytest
@$(PYTEST) || { rc=$$?; $(NO_TESTS); exit $$rc; }
endef

define run_docs
$(SPHINX)
@$(DOCS_DONE)
endef

# `make test` runs ruff first (seconds), then the docs build (one process, most of it the
# gallery's examples), mypy and pytest side by side, so that both cores stay busy through the
# test files' uneven tail: 18.3 → ~13 min in all on the 2-core machine. The output of mypy and
# Sphinx is held in files and printed after pytest's; everything must pass. A ruff failure, or
# Ctrl-C, stops the others too.
define run_checks
@logs=$$(mktemp -d); \
$(SPHINX) >"$$logs/docs" 2>&1 & docs_pid=$$!; \
trap 'kill $$docs_pid $${mypy_pid:-} 2>/dev/null || true; rm -rf "$$logs"' EXIT; \
echo "sphinx-build -W (the docs and their examples) runs beside the linters and pytest"; \
echo "$(RUFF_CHECK)" && $(RUFF_CHECK); \
echo "$(RUFF_FORMAT)" && $(RUFF_FORMAT); \
{ $(MYPY); } >"$$logs/mypy" 2>&1 & mypy_pid=$$!; \
echo "mypy runs beside pytest; its output follows pytest's"; \
rc=0; $(PYTEST) || rc=$$?; \
$(NO_TESTS); \
mypy_rc=0; wait $$mypy_pid || mypy_rc=$$?; \
echo "$(BIN)/mypy"; cat "$$logs/mypy"; \
docs_rc=0; wait $$docs_pid || docs_rc=$$?; \
cat "$$logs/docs"; \
if [ $$docs_rc -eq 0 ]; then $(DOCS_DONE); \
else echo "error: the docs build failed (exit $$docs_rc)" >&2; fi; \
[ $$rc -eq 0 ] && [ $$mypy_rc -eq 0 ] && [ $$docs_rc -eq 0 ]
endef

docs-serve:
	@test -f $(DOCS_OUT)/index.html || $(MAKE) --no-print-directory docs
	@echo "Serving $(DOCS_OUT) at http://localhost:8000/ (Ctrl-C stops)"
	$(BIN)/python -m http.server 8000 --bind 127.0.0.1 --directory $(DOCS_OUT)

clean:
	rm -rf build *.egg-info docs/_build docs/auto_examples docs/sg_execution_times.rst \
	  .pytest_cache .mypy_cache .ruff_cache .hypothesis
	find . -path ./$(VENV) -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +

# Also removes the venv; runs/ (demo and training outputs) is left alone.
distclean: clean
	rm -rf $(VENV)
