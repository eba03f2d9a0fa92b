# The two commands a new user needs: `make demo` and `make test`.
# Each sets up .venv first (idempotent; see tools/bootstrap.sh).
VENV ?= .venv
PY := $(VENV)/bin/python
OUT ?= demo_out

FUZZ_SECONDS ?= 60
FUZZ_SEED ?= 14
FUZZ_OUT ?= fuzz_out

.PHONY: setup setup-cxx setup-browser demo test test-slow test-browser test-numpy2 test-wheel test-blender blender-addon lint format bench fuzz clean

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

# The tests of what numpy 2.x changes, in a second venv with numpy 2.x (less the libopenvdb
# cross-checks: Debian's pyopenvdb is built for numpy 1.x). `make test` runs every test, these
# included, under numpy 1.x; what numpy 2 changes for vdbflow is
#   - bytes <-> arrays: frombuffer/view/tobytes, dtypes, half floats, byte order -- the .vdb codec
#     (test_vdb_*, test_grid), the cache writer and the readers of caches that lie (test_export_writer,
#     test_reliability), glTF buffers (test_gltf), OpenImageIO's and USD's arrays (test_motion2d,
#     test_render_outputs, test_outputs_small, test_plate, test_usd_curves, test_usd_basis, test_camera,
#     test_export_usd, test_dcc);
#   - the files vdbflow writes and reads back: motion.json and manifests (test_manifest, test_index),
#     key frames (test_keyframes, test_emit_keyframes), the .npz result file (test_cmd_advect_render,
#     test_emit_advect), reports and JSON (test_report, test_vdb_inspect);
#   - NEP 50's promotion rules (a Python or numpy scalar no longer widens a float32 array otherwise) and
#     the reprs of numpy scalars in messages: the value types (test_transform, test_strokes), sampling
#     (test_sample), and np.unique's return_inverse shape (test_sequence, test_export_rasterize);
#   - the numpy 2 arrays handed between numba's kernels: one shortened demo end to end (test_demo);
#     the kernels are the same machine code (numba's cache is keyed by numba's version and the CPU,
#     not numpy's: with the same numba in both venvs this run loads what `make test` compiled).
# The numerical tests of advection, export and drawing (convergence orders, analytic motions, refits)
# compute inside those same kernels and are left to `make test`; the numpy 2.0 removals (np.trapz, ...)
# are ruff's NPY rules over the whole tree in `make lint`.
NUMPY2_TESTS := $(addprefix tests/,$(addsuffix .py, \
	test_vdb_features test_vdb_roundtrip test_vdb_hostile test_vdb_properties test_vdb_levelset \
	test_vdb_kernels test_vdb_samples test_vdb_inspect test_grid test_export_writer test_reliability \
	test_gltf test_motion2d test_render_outputs test_outputs_small test_plate test_usd_curves test_usd_basis \
	test_camera test_export_usd test_dcc \
	test_manifest test_index test_keyframes test_emit_keyframes test_cmd_advect_render test_emit_advect \
	test_report test_transform test_strokes test_sample test_sequence test_export_rasterize test_demo))

test-numpy2:
	@VENV=.venv-np2 NUMPY_SPEC='numpy>=2' WITH_PYOPENVDB=0 WARM_KERNELS=0 tools/bootstrap.sh
	.venv-np2/bin/python -m pytest -m 'not slow and not pyopenvdb and not browser and not blender' $(NUMPY2_TESTS)

# The add-on and interchange tests (marker `blender`) in a real Blender: a third venv with bpy 4.5
# (Blender as a Python module, a 373 MB wheel; it pins numpy<2 as .venv does) and vdbflow (docs/blender.md).
test-blender:
	@VENV=.venv-blender EXTRA_SPEC='bpy==4.5.*' WITH_PYOPENVDB=0 WARM_KERNELS=0 tools/bootstrap.sh
	.venv-blender/bin/python -m pytest -m blender tests/blender

# The installable Blender add-on, dist/vdbflow_blender-VERSION.zip (Edit > Preferences > Add-ons > Install).
blender-addon:
	python3 tools/build_blender_addon.py

# The mutation fuzzer of the readers (tests/fuzz/, docs/reliability.md): FUZZ_SECONDS long, seeded;
# failures are saved as reproducers in tests/fuzz/reproducers/, the summary to $(FUZZ_OUT)/summary.json.
fuzz: setup
	$(PY) tests/fuzz/fuzz.py --seconds $(FUZZ_SECONDS) --seed $(FUZZ_SEED) --save \
		--summary $(FUZZ_OUT)/summary.json

bench: setup-cxx
	$(PY) benchmarks/run_all.py

clean:
	rm -rf $(VENV) .venv-np2 .venv-blender $(OUT) $(FUZZ_OUT)

# The wheel: built, installed into a fresh venv, `vdbflow demo --quick` run from it in an empty folder.
test-wheel: setup
	$(PY) -m pytest -m slow tests/test_wheel.py
