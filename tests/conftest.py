"""Suite-wide settings: Definitions read DATA_ROOT/PRESET once at import, so point them at a scratch lake."""

import os
import tempfile

os.environ.setdefault("DATA_ROOT", tempfile.mkdtemp(prefix="trajimitation-tests-"))
os.environ.setdefault("PRESET", "ci")
os.environ.setdefault("MPLBACKEND", "Agg")
