cmake_minimum_required(VERSION 3.18)
project(rs_ocp_core LANGUAGES CXX)

# The compiled core of rs_ocp: the NCP time step, its Jacobians and the smoothing sample loop against
# Pinocchio's C++ API (the `pin` wheel), bound with nanobind. Built by `pip install .` (scikit-build-core).
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python 3.10 COMPONENTS Interpreter Development.Module REQUIRED)
# the cmeel prefix of the installed `pin` wheel (Pinocchio's headers, libraries and CMake files)
execute_process(COMMAND "${Python_EXECUTABLE}" -m cmeel cmake
                OUTPUT_VARIABLE CMEEL_PREFIX OUTPUT_STRIP_TRAILING_WHITESPACE ERROR_QUIET)
list(APPEND CMAKE_PREFIX_PATH "${CMEEL_PREFIX}")
execute_process(COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
                OUTPUT_VARIABLE nanobind_ROOT OUTPUT_STRIP_TRAILING_WHITESPACE)
find_package(nanobind CONFIG REQUIRED)
find_package(pinocchio REQUIRED)

# NOMINSIZE: nanobind builds with -Os by default, which made Pinocchio's kernels 2.5x slower than from Python;
# RS_OCP_KEEP_SYMBOLS=ON keeps the symbols for profilers (valgrind, perf)
option(RS_OCP_KEEP_SYMBOLS "do not strip the module" OFF)
set(RS_OCP_STRIP "")
if(RS_OCP_KEEP_SYMBOLS)
  set(RS_OCP_STRIP NOSTRIP)
endif()
# Two translation units (a unity build of two groups of about the same compile time, one per core of a small CI
# machine): each file parses Pinocchio's headers for about 25 s, so eleven files spent most of their time parsing
# the same headers; RS_OCP_UNITY_BUILD=OFF compiles the files one by one (quicker rebuilds while developing)
set(RS_OCP_SOURCES_A src/core/step.cpp src/core/constraints.cpp src/core/kernels.cpp src/core/algorithms.cpp src/core/model_text.cpp
                     src/core/bench.cpp)
set(RS_OCP_SOURCES_B src/core/derivatives.cpp src/core/mode_system.cpp src/core/ddp.cpp src/core/smoothing.cpp
                     src/core/costs.cpp src/core/module.cpp)
nanobind_add_module(_core NOMINSIZE ${RS_OCP_STRIP} ${RS_OCP_SOURCES_A} ${RS_OCP_SOURCES_B})
option(RS_OCP_UNITY_BUILD "compile the module as two translation units" ON)
if(RS_OCP_UNITY_BUILD)
  set_target_properties(_core PROPERTIES UNITY_BUILD ON UNITY_BUILD_MODE GROUP)
  set_source_files_properties(${RS_OCP_SOURCES_A} PROPERTIES UNITY_GROUP a)
  set_source_files_properties(${RS_OCP_SOURCES_B} PROPERTIES UNITY_GROUP b)
endif()
target_link_libraries(_core PRIVATE pinocchio::pinocchio)
target_compile_options(_core PRIVATE -O3)
# installed, the module lands in site-packages/rs_ocp/ and libpinocchio_default.so in site-packages/cmeel.prefix/lib;
# a build tree (development) finds them in the build environment's prefix
set_target_properties(_core PROPERTIES INSTALL_RPATH "$ORIGIN/../cmeel.prefix/lib" BUILD_RPATH "${CMEEL_PREFIX}/lib")
install(TARGETS _core LIBRARY DESTINATION rs_ocp)
