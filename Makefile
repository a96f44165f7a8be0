# Two commands set up a fresh machine:
#   make demo   creates .venv, installs DepthLight-USD, runs the bundled sample end to end
#   make test   creates .venv, installs the test dependencies, runs the test suite
VENV   ?= .venv
PYTHON ?= python3
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.depthlight-installed
# NVIDIA's USD validator, in its own venv (its usd-core must not meet ours): tests/test_validator.py
NVVAL       ?= .venv-nvval
NVVAL_STAMP  = $(NVVAL)/.installed
NVVAL_PIN    = usd-validation-nvidia[usd,numpy]==1.23.0
# Blender as a Python module, in its own venv (bpy pins its Python: 3.11): tests/test_interop_blender.py
BPY_VENV   ?= .venv-bpy
BPY_PYTHON ?= python3.11
BPY_STAMP   = $(BPY_VENV)/.installed
BPY_PIN     = bpy==5.0.1

.PHONY: demo test bench llvm nvval bpy-venv clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

# Mitsuba's llvm_ad_rgb variant needs LLVM >= 17 (15/16 abort during a render):
# install libllvm19 with apt when running as root and none is present; never fatal.
llvm:
	@if ldconfig -p 2>/dev/null | grep -Eq 'libLLVM(-|\.so\.)?(1[7-9]|[2-9][0-9])'; then \
		echo "LLVM >= 17 present"; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
		(apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19 >/dev/null) \
		  && echo "installed libllvm19" || echo "libllvm19 not installed: Mitsuba will use scalar_rgb"; \
	else echo "no LLVM >= 17 and not root: Mitsuba will use scalar_rgb"; fi

# never fatal: without the validator tests/test_validator.py skips and says why
nvval: $(NVVAL_STAMP)
$(NVVAL_STAMP):
	@($(PYTHON) -m venv $(NVVAL) && $(NVVAL)/bin/python -m pip install -q --upgrade pip \
	  && $(NVVAL)/bin/python -m pip install -q '$(NVVAL_PIN)' && touch $(NVVAL_STAMP) \
	  && echo "installed $(NVVAL_PIN) into $(NVVAL)") \
	  || echo "$(NVVAL_PIN) not installed: tests/test_validator.py will skip"

# never fatal: without python3.11 or the wheel tests/test_interop_blender.py skips and says why
# (.ci/run sets DEPTHLIGHT_REQUIRE_BPY=1: there it fails instead)
bpy-venv: $(BPY_STAMP)
$(BPY_STAMP):
	@(command -v $(BPY_PYTHON) >/dev/null && $(BPY_PYTHON) -m venv $(BPY_VENV) \
	  && $(BPY_VENV)/bin/python -m pip install -q --upgrade pip \
	  && $(BPY_VENV)/bin/python -m pip install -q '$(BPY_PIN)' && touch $(BPY_STAMP) \
	  && echo "installed $(BPY_PIN) into $(BPY_VENV)") \
	  || echo "$(BPY_PIN) not installed (needs $(BPY_PYTHON)): tests/test_interop_blender.py will skip"

demo: $(STAMP) llvm
	$(VENV)/bin/depthlight run samples/classroom.jpg --fov 90 --camera-height 1.2 \
	    --object samples/bunny.ply --at 0.4,0.76,2.2 --scale 1.5 --out shots/classroom --force --render --comp

test: $(STAMP) llvm nvval bpy-venv
	$(PY) -m pytest -q --durations=15

bench: $(STAMP)
	$(VENV)/bin/depthlight bench --stages

clean:
	rm -rf shots $(VENV) $(NVVAL) $(BPY_VENV)
