"""Files at the boundary: trials in, results out (atomically), the bundled demo data. No Pinocchio here."""

from limbmodel.io.atomic import atomic_write_bytes, atomic_write_text
from limbmodel.io.demo import demo_trial_path
from limbmodel.io.trial import Trial, read_trial

__all__ = ["Trial", "atomic_write_bytes", "atomic_write_text", "demo_trial_path", "read_trial"]
