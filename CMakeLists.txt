# The compiled per-frame kernel, limbmodel._kernel, against the Pinocchio of the pin wheel it is built with.
cmake_minimum_required(VERSION 3.18)
project(limbmodel_kernel LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)  # standard C++17 (-std=c++17), no GNU extensions
# The row formatter (cpp/csv_format.cpp) needs floating-point std::to_chars: GCC 11 (libstdc++ 11) or later.
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU" AND CMAKE_CXX_COMPILER_VERSION VERSION_LESS 11)
  message(FATAL_ERROR "limbmodel needs GCC 11 or later (floating-point std::to_chars); found ${CMAKE_CXX_COMPILER_VERSION}")
endif()
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python 3.10 REQUIRED COMPONENTS Interpreter Development.Module)
execute_process(
  COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
  OUTPUT_VARIABLE nanobind_ROOT OUTPUT_STRIP_TRAILING_WHITESPACE COMMAND_ERROR_IS_FATAL ANY)
find_package(nanobind CONFIG REQUIRED)

# Pinocchio and its dependencies (Eigen, Boost, urdfdom, coal) come from the cmeel wheels of the build
# environment (pin, cmeel-eigen, ...), whose CMake packages live under their prefix: `python -m cmeel cmake`.
# The kernel links Pinocchio's exported targets, which carry its compile definitions and include directories.
execute_process(
  COMMAND "${Python_EXECUTABLE}" -m cmeel cmake
  OUTPUT_VARIABLE cmeel_prefixes OUTPUT_STRIP_TRAILING_WHITESPACE ERROR_QUIET COMMAND_ERROR_IS_FATAL ANY)
string(REPLACE ":" ";" cmeel_prefixes "${cmeel_prefixes}")
list(PREPEND CMAKE_PREFIX_PATH ${cmeel_prefixes})
# pinocchioConfig finds Boost with CMake's FindBoost module, which warns about any Boost newer than it knows.
set(Boost_NO_WARN_NEW_VERSIONS ON)
find_package(pinocchio CONFIG REQUIRED)
message(STATUS "Pinocchio ${pinocchio_VERSION}: ${pinocchio_DIR}")

# One set of optimisation flags: CMake's Release -O3 (cmake.build-type in pyproject.toml); NOMINSIZE keeps
# nanobind from adding its -Os to either module.
nanobind_add_module(_kernel NB_STATIC NOMINSIZE cpp/bindings.cpp)
target_compile_options(_kernel PRIVATE -Wall)
# No -march=native: Eigen's alignment then differs from the wheel's Pinocchio and it crashes.
target_link_libraries(_kernel PRIVATE pinocchio::pinocchio_default pinocchio::pinocchio_parsers)
# At run time the libraries are those of the installed pin wheel: site-packages/cmeel.prefix/lib.
if(APPLE)
  set(origin "@loader_path")
else()
  set(origin "$ORIGIN")
endif()
set_target_properties(_kernel PROPERTIES INSTALL_RPATH "${origin}/../cmeel.prefix/lib" BUILD_WITH_INSTALL_RPATH ON)
install(TARGETS _kernel LIBRARY DESTINATION limbmodel)

# The result files' row formatter: plain C++, no Pinocchio.
nanobind_add_module(_rows NB_STATIC NOMINSIZE cpp/rows_module.cpp cpp/csv_format.cpp)
target_compile_options(_rows PRIVATE -Wall)
install(TARGETS _rows LIBRARY DESTINATION limbmodel/io)
