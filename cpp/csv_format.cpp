// format_rows: CSV rows from columns of floats or strings, each with a %-format of Python's
// ('%.9f', '%.3e', '%.0f', '%s'). Every float is correctly rounded, as Python's own formatting is, so
// the text is the same to the last digit: fixed formats by exact integer arithmetic where the value
// fits 64 bits, the rest with std::to_chars. NaN is 'nan' whatever its sign bit, as in Python.
#include "csv_format.hpp"

#include <charconv>
#include <cstdint>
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

// 5^0 .. 5^17: 10^p = 5^p · 2^p.
constexpr uint64_t POW5[18] = {1ull,           5ull,           25ull,           125ull,           625ull,
                               3125ull,        15625ull,       78125ull,        390625ull,        1953125ull,
                               9765625ull,     48828125ull,    244140625ull,    1220703125ull,    6103515625ull,
                               30517578125ull, 152587890625ull, 762939453125ull};

// An unsigned 128-bit integer as two 64-bit limbs: the exact products below, in standard C++.
struct U128 {
  uint64_t hi = 0, lo = 0;
};

// a · b exactly, from four 32 × 32 -> 64-bit products.
U128 multiply(uint64_t a, uint64_t b) {
  const uint64_t mask = 0xffffffffull;
  const uint64_t a0 = a & mask, a1 = a >> 32, b0 = b & mask, b1 = b >> 32;
  const uint64_t p00 = a0 * b0, p01 = a0 * b1, p10 = a1 * b0, p11 = a1 * b1;
  const uint64_t middle = (p00 >> 32) + (p01 & mask) + (p10 & mask);  // < 3 · 2^32
  return {p11 + (p01 >> 32) + (p10 >> 32) + (middle >> 32), (middle << 32) | (p00 & mask)};
}

// x >> r for 0 < r < 128.
U128 shift_right(const U128& x, int r) {
  if (r >= 64) return {0, x.hi >> (r - 64)};
  return {x.hi >> r, (x.lo >> r) | (x.hi << (64 - r))};
}

// Bit i (0 <= i < 128) of x, and whether any bit below i is set.
bool bit(const U128& x, int i) { return ((i < 64 ? x.lo >> i : x.hi >> (i - 64)) & 1) != 0; }
bool any_below(const U128& x, int i) {
  if (i <= 64) return i > 0 && (i == 64 ? x.lo != 0 : (x.lo & ((1ull << i) - 1)) != 0);
  return x.lo != 0 || (x.hi & ((1ull << (i - 64)) - 1)) != 0;
}

// %.<precision>f of a finite x by exact integer arithmetic: |x| = m·2^k with m < 2^53, so |x|·10^p = m·5^p·2^(k+p),
// rounded half to even as printf and Python do. Returns false (nothing appended) where the rounded value does not
// fit 64 bits or precision > 17; std::to_chars does those.
bool append_fixed_exact(std::string& out, double x, int precision) {
  if (precision > 17) return false;
  uint64_t n = 0;
  if (x != 0.0) {
    int exponent;
    const double fraction = std::frexp(std::fabs(x), &exponent);  // in [0.5, 1)
    const uint64_t m = static_cast<uint64_t>(std::ldexp(fraction, 53));  // exact: 2^52 <= m < 2^53
    const U128 scaled = multiply(m, POW5[precision]);  // < 2^93
    const int s = exponent - 53 + precision;  // |x|·10^p = scaled · 2^s
    if (s >= 0) {
      if (s >= 64 || scaled.hi != 0 || (s > 0 && (scaled.lo >> (64 - s)) != 0)) return false;
      n = scaled.lo << s;
    } else if (-s < 127) {
      const int r = -s;
      const U128 q = shift_right(scaled, r);
      if (q.hi != 0) return false;
      n = q.lo;
      // the remainder scaled mod 2^r against half = 2^(r-1): above it, or equal and n odd, rounds up
      if (bit(scaled, r - 1) && (any_below(scaled, r - 1) || (n & 1))) {
        if (n == UINT64_MAX) return false;
        ++n;
      }
    }  // else |x|·10^p < 2^93 / 2^127: rounds to 0
  }
  // Digits, least significant first, two at a time.
  static constexpr char PAIRS[] =
      "00010203040506070809101112131415161718192021222324252627282930313233343536373839"
      "40414243444546474849505152535455565758596061626364656667686970717273747576777879"
      "8081828384858687888990919293949596979899";
  char digits[24];
  int length = 0;
  uint64_t v = n;
  while (v >= 100) {
    const unsigned pair = static_cast<unsigned>(v % 100);
    v /= 100;
    digits[length++] = PAIRS[2 * pair + 1];
    digits[length++] = PAIRS[2 * pair];
  }
  if (v >= 10) {
    digits[length++] = PAIRS[2 * v + 1];
    digits[length++] = PAIRS[2 * v];
  } else {
    digits[length++] = static_cast<char>('0' + v);
  }
  while (length < precision + 1) digits[length++] = '0';  // at least one digit before the point
  char text[32];
  int k = 0;
  if (std::signbit(x)) text[k++] = '-';
  for (int i = length - 1; i >= 0; --i) {
    text[k++] = digits[i];
    if (i == precision && precision > 0) text[k++] = '.';
  }
  out.append(text, k);
  return true;
}

void append_number(std::string& out, double x, const Format& f) {
  if (std::isnan(x)) {
    out += "nan";
    return;
  }
  if (f.kind == std::chars_format::fixed && std::isfinite(x) && append_fixed_exact(out, x, f.precision)) return;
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
  std::vector<nb::list> texts(m);  // kept alive while their items are read by PyList_GET_ITEM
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
  std::vector<const double*> data(m, nullptr);
  std::vector<int64_t> stride(m, 0);
  for (size_t j = 0; j < m; ++j) {
    if (!parsed[j].text) {
      data[j] = numbers[j].data();
      stride[j] = numbers[j].stride(0);
    }
  }
  std::string out;
  out.reserve(n * m * 14);
  for (size_t i = 0; i < n; ++i) {
    for (size_t j = 0; j < m; ++j) {
      if (j > 0) out += ',';
      if (parsed[j].text) {
        Py_ssize_t size;
        const char* s = PyUnicode_AsUTF8AndSize(PyList_GET_ITEM(texts[j].ptr(), static_cast<Py_ssize_t>(i)), &size);
        if (s == nullptr) throw nb::python_error();
        out.append(s, static_cast<size_t>(size));
      } else {
        append_number(out, data[j][static_cast<int64_t>(i) * stride[j]], parsed[j]);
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
