# Two commands: `make demo` and `make test`. Both create (or reuse) the virtual
# environment in .venv on Python 3.11 and install the pinned dependencies once;
# the stamp file makes a second run skip the install unless a requirements file
# or setup.py changed. Then the interface package interfaces/creps_ros_interfaces
# is built with colcon and installed into .venv itself (its libraries in .venv/lib,
# its Python in site-packages, its definitions in .venv/share, where the ROS wheels
# put theirs), rebuilt whenever one of its files changes; before it, where no ROS
# install provides tf2_msgs, the venv's copy interfaces/tf2_msgs (TFMessage only).
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= out

IFACE_DIR   := interfaces/creps_ros_interfaces
TF2_DIR     := interfaces/tf2_msgs
IFACE_SRC   := $(shell find $(IFACE_DIR) $(TF2_DIR) -type f)
IFACE_STAMP := $(VENV)/.interfaces
ABS_VENV    := $(abspath $(VENV))
# the build runs inside the venv: its cmake packages (AMENT_PREFIX_PATH), its python
BUILD_ENV := AMENT_PREFIX_PATH=$(ABS_VENV) CMAKE_PREFIX_PATH=$(ABS_VENV) \
	PATH=$(ABS_VENV)/bin:$$PATH
COLCON := $(BUILD_ENV) $(BIN)/colcon --log-base $(VENV)/colcon/log
CMAKE_ARGS := -DPython3_EXECUTABLE=$(ABS_VENV)/bin/python -DBUILD_TESTING=OFF
# exits 0 when the venv imports a tf2_msgs that is not the copy built from $(TF2_DIR)
# (a ROS install's): then that one is used and the copy is not built
TF2_ELSEWHERE := $(BIN)/python -c "import sys, pathlib, tf2_msgs.msg as m; \
	xml = pathlib.Path(m.__file__).parents[5] / 'share/tf2_msgs/package.xml'; \
	sys.exit('creps_ros' in xml.read_text())"
TF2_BUILD := $(VENV)/colcon/build/tf2_msgs

.PHONY: demo test test-fast test-cpu-variants lint bench clean venv

lint: $(IFACE_STAMP)
	$(BIN)/python -m ruff check creps_ros test

venv: $(IFACE_STAMP)

$(STAMP): requirements.txt requirements-test.txt requirements-build.txt setup.py setup.cfg \
		package.xml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip==25.3 setuptools==80.9.0
	$(BIN)/python -m pip install --quiet -r requirements.txt -r requirements-test.txt \
		-r requirements-build.txt
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

# $(TF2_DIR) holds COLCON_IGNORE (in a ROS workspace it would shadow the real tf2_msgs,
# which has more types), so it is built with cmake itself, the toolchain colcon drives.
# colcon's merge install into the venv: no setup file to source. The ROS wheels' loader
# hook (ros_wheels_bootstrapper.pth) puts .venv/lib on the library path of every python
# started from the venv, so rclpy finds the generated type support libraries there.
$(IFACE_STAMP): $(STAMP) $(IFACE_SRC)
	@command -v cmake >/dev/null || { echo "cmake and a C/C++ compiler are needed to \
	build $(IFACE_DIR) (apt-get install cmake g++)"; exit 1; }
	mkdir -p $(VENV)/colcon
	: > $(VENV)/colcon/build.log
	if $(TF2_ELSEWHERE) 2>/dev/null; then echo "tf2_msgs: the installed one"; else \
		$(BUILD_ENV) cmake -S $(TF2_DIR) -B $(TF2_BUILD) -DCMAKE_INSTALL_PREFIX=$(ABS_VENV) \
			$(CMAKE_ARGS) >> $(VENV)/colcon/build.log 2>&1 \
		&& $(BUILD_ENV) cmake --build $(TF2_BUILD) -j 2 >> $(VENV)/colcon/build.log 2>&1 \
		&& cmake --install $(TF2_BUILD) >> $(VENV)/colcon/build.log 2>&1 \
		|| { tail -n 60 $(VENV)/colcon/build.log; exit 1; }; fi
	$(COLCON) build --merge-install --base-paths $(IFACE_DIR) \
		--build-base $(VENV)/colcon/build --install-base $(ABS_VENV) \
		--cmake-args $(CMAKE_ARGS) \
		>> $(VENV)/colcon/build.log 2>&1 || { tail -n 60 $(VENV)/colcon/build.log; exit 1; }
	$(BIN)/python -c "from creps_ros_interfaces.msg import GateVerdict; \
	from tf2_msgs.msg import TFMessage; \
	from rclpy.type_support import check_for_type_support as c; c(GateVerdict); c(TFMessage)"
	touch $(IFACE_STAMP)

demo: $(IFACE_STAMP)
	$(BIN)/python -m creps_ros demo --out $(OUT)/demo

test: $(IFACE_STAMP)
	$(BIN)/python -m ruff check creps_ros test
	$(BIN)/python -m pytest
	$(MAKE) --no-print-directory test-cpu-variants

# "another CPU" on any machine: the numerical tests (core, simulator, perception,
# learning) again with numpy's widest SIMD paths switched off and OpenBLAS on an older
# kernel, so a result that holds only on this CPU's instruction set fails here and not on
# a user's machine. numpy ignores a feature the CPU does not have; OPENBLAS_CORETYPE is
# read by numpy's and scipy's OpenBLAS alike.
AVX512 := AVX512F AVX512CD AVX512_KNL AVX512_KNM AVX512_SKX AVX512_CLX AVX512_CNL AVX512_ICL \
	AVX512_SPR
CPU_TESTS := test/core test/sim test/perception test/learning -m "not slow" -q -p no:cacheprovider
test-cpu-variants: $(IFACE_STAMP)
	@echo "numerical tests without AVX-512, OpenBLAS on Haswell kernels"
	NPY_DISABLE_CPU_FEATURES="$(AVX512)" OPENBLAS_CORETYPE=Haswell \
		$(BIN)/python -m pytest $(CPU_TESTS)
	@echo "numerical tests without AVX-512, AVX2 and FMA3, OpenBLAS on Sandybridge kernels"
	NPY_DISABLE_CPU_FEATURES="$(AVX512) AVX2 FMA3" OPENBLAS_CORETYPE=Sandybridge \
		$(BIN)/python -m pytest $(CPU_TESTS)

# the developer's inner loop: lint and every test not marked slow (multi-process graphs,
# full simulated episodes); CI runs the whole suite with `make test`
test-fast: $(IFACE_STAMP)
	$(BIN)/python -m ruff check creps_ros test
	$(BIN)/python -m pytest -m "not slow"

bench: $(IFACE_STAMP)
	$(BIN)/python -m creps_ros.bench.dual_solve

clean:
	rm -rf $(VENV) $(OUT) build *.egg-info
