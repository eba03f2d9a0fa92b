# The two commands a new user needs: `make demo` and `make test`.
# Each sets up .venv first (idempotent; see tools/bootstrap.sh).
VENV ?= .venv
PY := $(VENV)/bin/python
OUT ?= demo_out

FUZZ_SECONDS ?= 60
FUZZ_SEED ?= 14
FUZZ_OUT ?= fuzz_out

.PHONY: setup setup-cxx setup-browser demo test test-slow test-browser test-numpy2 test-wheel lint format bench fuzz clean

setup:
	@tools/bootstrap.sh

# setup, plus the C++ pieces (libopenvdb-dev, its headers' dependencies, g++) that the tests'
# and benchmarks' cross-checks against OpenVDB's own C++ compile against.
setup-cxx:
	@WITH_BENCH=1 tools/bootstrap.sh

# setup, plus Debian's chromium and chromium-driver, which the browser test drives (selenium).
setup-browser:
	@WITH_BROWSER=1 tools/bootstrap.sh

demo: setup
	$(VENV)/bin/vdbflow demo --out $(OUT)

test: setup-cxx
	$(PY) -m pytest

# The layer contract (.importlinter), ruff's lint and ruff's formatting.
lint: setup
	$(VENV)/bin/lint-imports --config .importlinter
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

# Reformat the tree with ruff (`make lint` checks it).
format: setup
	$(VENV)/bin/ruff format .

test-slow: setup-cxx
	$(PY) -m pytest -m slow

# `vdbflow view`'s page in a real headless Chromium (tests marked `browser`, left out of `make test`).
test-browser: setup-browser
	$(PY) -m pytest -m browser

# The suite, less the libopenvdb cross-checks, in a second venv with numpy 2.x.
test-numpy2:
	@VENV=.venv-np2 NUMPY_SPEC='numpy>=2' WITH_PYOPENVDB=0 WARM_KERNELS=0 tools/bootstrap.sh
	.venv-np2/bin/python -m pytest -m 'not slow and not pyopenvdb and not browser'

# The mutation fuzzer of the readers (tests/fuzz/, docs/reliability.md): FUZZ_SECONDS long, seeded;
# failures are saved as reproducers in tests/fuzz/reproducers/, the summary to $(FUZZ_OUT)/summary.json.
fuzz: setup
	$(PY) tests/fuzz/fuzz.py --seconds $(FUZZ_SECONDS) --seed $(FUZZ_SEED) --save \
		--summary $(FUZZ_OUT)/summary.json

bench: setup-cxx
	$(PY) benchmarks/run_all.py

clean:
	rm -rf $(VENV) .venv-np2 $(OUT) $(FUZZ_OUT)

# The wheel: built, installed into a fresh venv, `vdbflow demo --quick` run from it in an empty folder.
test-wheel: setup
	$(PY) -m pytest -m slow tests/test_wheel.py
