# The compiled per-frame kernel, limbmodel._kernel, against the Pinocchio of the pin wheel it is built with.
cmake_minimum_required(VERSION 3.18)
project(limbmodel_kernel LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python 3.10 REQUIRED COMPONENTS Interpreter Development.Module)
execute_process(
  COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
  OUTPUT_VARIABLE nanobind_ROOT OUTPUT_STRIP_TRAILING_WHITESPACE COMMAND_ERROR_IS_FATAL ANY)
find_package(nanobind CONFIG REQUIRED)

# Pinocchio, Eigen, Boost and the URDF headers come from the cmeel wheels of the build environment
# (pin, cmeel-eigen, cmeel-urdfdom-headers): `python -m cmeel cmake` lists their prefixes.
execute_process(
  COMMAND "${Python_EXECUTABLE}" -m cmeel cmake
  OUTPUT_VARIABLE cmeel_prefixes OUTPUT_STRIP_TRAILING_WHITESPACE ERROR_QUIET COMMAND_ERROR_IS_FATAL ANY)
string(REPLACE ":" ";" cmeel_prefixes "${cmeel_prefixes}")
find_path(PINOCCHIO_INCLUDE pinocchio/config.hpp PATHS ${cmeel_prefixes} PATH_SUFFIXES include REQUIRED NO_DEFAULT_PATH)
find_path(EIGEN_INCLUDE Eigen/Core PATHS ${cmeel_prefixes} PATH_SUFFIXES include/eigen3 REQUIRED NO_DEFAULT_PATH)
find_path(BOOST_INCLUDE boost/variant.hpp PATHS ${cmeel_prefixes} PATH_SUFFIXES include REQUIRED NO_DEFAULT_PATH)
find_path(URDFDOM_HEADERS_INCLUDE urdf_model/model.h PATHS ${cmeel_prefixes}
          PATH_SUFFIXES include/urdfdom_headers include REQUIRED NO_DEFAULT_PATH)
find_library(PINOCCHIO_DEFAULT pinocchio_default PATHS ${cmeel_prefixes} PATH_SUFFIXES lib REQUIRED NO_DEFAULT_PATH)
find_library(PINOCCHIO_PARSERS pinocchio_parsers PATHS ${cmeel_prefixes} PATH_SUFFIXES lib REQUIRED NO_DEFAULT_PATH)
message(STATUS "Pinocchio: ${PINOCCHIO_INCLUDE}, ${PINOCCHIO_DEFAULT}")

nanobind_add_module(_kernel NB_STATIC cpp/bindings.cpp)
target_include_directories(_kernel SYSTEM PRIVATE
  ${PINOCCHIO_INCLUDE} ${EIGEN_INCLUDE} ${BOOST_INCLUDE} ${URDFDOM_HEADERS_INCLUDE})
# The definitions Pinocchio's own CMake targets export (pinocchio_headers, pinocchio_default, pinocchio_parsers).
target_compile_definitions(_kernel PRIVATE
  BOOST_MPL_LIMIT_LIST_SIZE=30 BOOST_MPL_LIMIT_VECTOR_SIZE=30 BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS
  BOOST_FUSION_INVOKE_MAX_ARITY=12 PINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION PINOCCHIO_WITH_URDFDOM
  PINOCCHIO_URDFDOM_HEADERS_MAJOR_VERSION=3 PINOCCHIO_URDFDOM_HEADERS_MINOR_VERSION=0 PINOCCHIO_URDFDOM_HEADERS_PATCH_VERSION=0)
# No -march=native: Eigen's alignment then differs from the wheel's Pinocchio and it crashes.
target_compile_options(_kernel PRIVATE -O2 -Wall)
target_link_libraries(_kernel PRIVATE ${PINOCCHIO_DEFAULT} ${PINOCCHIO_PARSERS})
# At run time the libraries are those of the installed pin wheel: site-packages/cmeel.prefix/lib.
if(APPLE)
  set(origin "@loader_path")
else()
  set(origin "$ORIGIN")
endif()
set_target_properties(_kernel PROPERTIES INSTALL_RPATH "${origin}/../cmeel.prefix/lib" BUILD_WITH_INSTALL_RPATH ON)
install(TARGETS _kernel LIBRARY DESTINATION limbmodel)

# The result files' row formatter: plain C++, no Pinocchio.
nanobind_add_module(_rows NB_STATIC cpp/rows_module.cpp cpp/csv_format.cpp)
target_compile_options(_rows PRIVATE -O2 -Wall)
install(TARGETS _rows LIBRARY DESTINATION limbmodel/io)
