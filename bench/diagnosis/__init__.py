"""Mismatch diagnosis: locate where a recording departs from the model, name and fit the physics."""

from bench.diagnosis.diagnose import diagnose_path, diagnose_recording  # noqa: F401
