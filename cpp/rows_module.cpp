// limbmodel.io._rows: result-file rows formatted in C++ (no Pinocchio: writing results does not need it).
#include <nanobind/nanobind.h>

#include "csv_format.hpp"

NB_MODULE(_rows, m) {
  m.doc() = "CSV rows of limbmodel's result files, the same text as Python's %-formatting.";
  limbmodel::bind_csv_format(m);
}
