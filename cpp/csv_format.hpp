// Result-file rows formatted in C++: the same text as Python's %-formatting, to the digit.
#pragma once

#include <nanobind/nanobind.h>

namespace limbmodel {

/// Adds format_rows(columns, formats) -> bytes to the module.
void bind_csv_format(nanobind::module_& m);

}  // namespace limbmodel
