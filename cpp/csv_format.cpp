// format_rows: CSV rows from columns of floats or strings, each with a %-format of Python's
// ('%.9f', '%.3e', '%.0f', '%s'). Floats are printed with std::to_chars, correctly rounded as
// Python's own formatting is, so the text is the same to the last digit; NaN is 'nan' whatever
// its sign bit, as in Python.
#include "csv_format.hpp"

#include <charconv>
#include <cmath>
#include <cstring>
#include <stdexcept>
#include <string>
#include <vector>

#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

namespace nb = nanobind;

namespace limbmodel {
namespace {

struct Format {
  bool text = false;
  std::chars_format kind = std::chars_format::fixed;
  int precision = 0;
};

Format parse_format(const std::string& f) {
  Format out;
  if (f == "%s") {
    out.text = true;
    return out;
  }
  // %.<digits>f or %.<digits>e
  if (f.size() < 4 || f[0] != '%' || f[1] != '.' || (f.back() != 'f' && f.back() != 'e'))
    throw std::invalid_argument("unsupported column format '" + f + "': use %s, %.<n>f or %.<n>e");
  const std::string digits = f.substr(2, f.size() - 3);
  if (digits.empty() || digits.size() > 2 || digits.find_first_not_of("0123456789") != std::string::npos)
    throw std::invalid_argument("unsupported column format '" + f + "': use %s, %.<n>f or %.<n>e");
  out.precision = std::stoi(digits);
  out.kind = f.back() == 'f' ? std::chars_format::fixed : std::chars_format::scientific;
  return out;
}

void append_number(std::string& out, double x, const Format& f) {
  if (std::isnan(x)) {
    out += "nan";
    return;
  }
  char buffer[512];  // %.99f of the largest double: a sign, 309 digits, a point and 99 decimals
  const auto result = std::to_chars(buffer, buffer + sizeof buffer, x, f.kind, f.precision);
  if (result.ec != std::errc()) throw std::runtime_error("a number could not be formatted");
  out.append(buffer, result.ptr);
}

nb::bytes format_rows(const nb::list& columns, const std::vector<std::string>& formats) {
  const size_t m = columns.size();
  if (formats.size() != m) throw std::invalid_argument("format_rows needs one format per column");
  std::vector<Format> parsed;
  std::vector<nb::ndarray<const double, nb::ndim<1>, nb::device::cpu>> numbers(m);
  std::vector<nb::list> texts(m);
  size_t n = 0;
  for (size_t j = 0; j < m; ++j) {
    parsed.push_back(parse_format(formats[j]));
    size_t length;
    if (parsed[j].text) {
      if (!nb::isinstance<nb::list>(columns[j])) throw std::invalid_argument("a %s column must be a list of str");
      texts[j] = nb::borrow<nb::list>(columns[j]);
      length = texts[j].size();
    } else {
      numbers[j] = nb::cast<nb::ndarray<const double, nb::ndim<1>, nb::device::cpu>>(columns[j]);
      length = numbers[j].shape(0);
    }
    if (j == 0) n = length;
    if (length != n) throw std::invalid_argument("columns of unequal length");
  }
  std::string out;
  out.reserve(n * m * 14);
  for (size_t i = 0; i < n; ++i) {
    for (size_t j = 0; j < m; ++j) {
      if (j > 0) out += ',';
      if (parsed[j].text) {
        Py_ssize_t size;
        const char* s = PyUnicode_AsUTF8AndSize(texts[j][i].ptr(), &size);
        if (s == nullptr) throw nb::python_error();
        out.append(s, static_cast<size_t>(size));
      } else {
        append_number(out, numbers[j].view()(i), parsed[j]);
      }
    }
    out += '\n';
  }
  return nb::bytes(out.data(), out.size());
}

}  // namespace

void bind_csv_format(nb::module_& m) {
  m.def("format_rows", &format_rows, nb::arg("columns"), nb::arg("formats"),
        "CSV rows (bytes, UTF-8, one '\\n' per row) from equal-length columns: 1-D float64 arrays, or lists of\n"
        "str for '%s'; formats are Python %-formats ('%.9f', '%.3e', '%.0f', '%s'), printed to the same digits.");
}

}  // namespace limbmodel
