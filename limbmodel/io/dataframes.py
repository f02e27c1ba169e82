"""Result objects as pandas DataFrames: the columns, names and units of their CSV files.

pandas is optional: it is imported only here, when a ``to_dataframe()`` method is called; without it the
call raises :class:`~limbmodel.errors.MissingDependencyError` with the install command. A frame's values
are the arrays the CSV writer formats (full precision, the files' units: deg, mm, N, N·m), so a DataFrame
equals its file read back to the file's printed precision; ``status`` is a string column and
three-actuator ``singular`` a boolean one.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from limbmodel.errors import MissingDependencyError
from limbmodel.io.writers import Column

PANDAS_MISSING = "to_dataframe() needs pandas, which is not installed: pip install pandas"


def import_pandas():
    """The pandas module, or a MissingDependencyError saying how to install it."""
    try:
        import pandas
    except ImportError:
        raise MissingDependencyError(PANDAS_MISSING) from None
    return pandas


def columns_to_dataframe(columns: Sequence[Column]):
    """A DataFrame of writer columns.

    Parameters
    ----------
    columns
        (name, values, %-format) per column, as the writers make them.

    Returns
    -------
    pandas.DataFrame
        '%s' columns as strings ('singular' as booleans), '%.0f' ones as integers, the rest as floats.
    """
    pd = import_pandas()
    data = {}
    for name, values, fmt in columns:
        values = np.asarray(values)
        if name == "singular":
            data[name] = values.astype(str) == "true"
        elif fmt == "%s":
            data[name] = values.astype(str)
        elif fmt == "%.0f":
            data[name] = values.astype(np.int64)
        else:
            data[name] = values.astype(float)
    return pd.DataFrame(data)
