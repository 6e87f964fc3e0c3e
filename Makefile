# Displaced Normal Baker: set-up, demo, tests, benchmark.
#   make demo    bake the paper's example into out/ (sets up .venv on first use)
#   make test    lint (ruff.toml) and run the test suite (Blender 5.3 as the bpy module)
#   make bench   benchmark against Blender's own Cycles bake
#   make build   the extension zips (dist/), one per platform, with its OpenEXR, numba and llvmlite wheels
#   make test-lts  the test suite on Blender 4.2 LTS and 4.5 LTS (bpy on Python 3.11)

VENV    := .venv
PY      := $(VENV)/bin/python
PY313   := $(shell PYENV_VERSION=3.13.0 python3.13 -c 'import sys; print(sys.executable)' 2>/dev/null)
PY311   := $(shell PYENV_VERSION=3.11.7 python3.11 -c 'import sys; print(sys.executable)' 2>/dev/null)
LTS     := 4.2 4.5

.PHONY: all venv demo test test-lts bench build clean

all: test

$(VENV)/.installed: requirements.txt
	@if [ -z "$(PY313)" ]; then \
	  if command -v pyenv >/dev/null; then pyenv install -s 3.13.0; \
	  else echo "error: Python 3.13 is needed (bpy 5.3 is built for it): install python3.13 or pyenv"; exit 1; fi; fi
	@py="$(PY313)"; [ -n "$$py" ] || py=$$(PYENV_VERSION=3.13.0 python3.13 -c 'import sys; print(sys.executable)'); \
	  [ -x $(PY) ] || "$$py" -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.txt
	@touch $@

venv: $(VENV)/.installed

demo: venv
	@mkdir -p out
	$(PY) bake.py -- --demo --maps all --output out/demo.exr
	$(PY) bake.py -- --demo --maps all --space object --method paper --output out/demo_object.exr --quiet
	$(PY) tools/figure.py out/demo_object.exr out/
	$(PY) tools/render_figure.py out/figure.png
	@echo "out/demo.exr: the four normal maps in tangent space (displaced_normal, normal, geometric_normal, geometric_displaced_normal), height, displacement (tangent space) and curvature, position and displaced_position in object space, coverage"
	@echo "out/maps.png: the four object-space maps side by side (the paper's Figure 2, bottom row)"
	@echo "out/figure.png: Cycles renders with the original normals, the geometric displaced and the displaced normal maps, over the four maps"

# the extension zips, as Blender installs them: one per platform (linux_x64, macos_arm64, macos_x64,
# windows_x64), each with that platform's OpenEXR, numba and llvmlite wheels for Python 3.11 and 3.13
# (a wheel missing from the index: that zip goes without it, the build says so)
build: venv
	$(PY) tools/build.py --output-dir dist

test: venv
	$(PY) -m ruff check --no-cache .
	$(PY) -m pytest -q tests

# Blender 4.2 and 4.5 LTS: their bpy wheels are built for Python 3.11
$(VENV)-%/.installed: requirements-%.txt
	@py="$(PY311)"; if [ -z "$$py" ]; then \
	  if command -v pyenv >/dev/null; then pyenv install -s 3.11.7; py=$$(PYENV_VERSION=3.11.7 python3.11 -c 'import sys; print(sys.executable)'); \
	  else echo "error: Python 3.11 is needed for the LTS bpy modules: install python3.11 or pyenv"; exit 1; fi; fi; \
	  [ -x $(VENV)-$*/bin/python ] || "$$py" -m venv $(VENV)-$*
	$(VENV)-$*/bin/python -m pip install --quiet --upgrade pip
	$(VENV)-$*/bin/python -m pip install --quiet -r requirements-$*.txt
	@touch $@

test-lts: $(foreach v,$(LTS),$(VENV)-$(v)/.installed)
	@for v in $(LTS); do echo "== Blender $$v"; $(VENV)-$$v/bin/python -m pytest -q tests || exit 1; done

bench: venv
	$(PY) tools/benchmark.py

clean:
	rm -rf out build dist .pytest_cache
