# GENERATED FILE - DO NOT EDIT.
# Written by derive (python -m derive) from derive/*.py (sha256 0f54cafa292e2c5a),
# SymPy 1.14.0, CasADi 3.8.2. Regenerate with `make derive`.
"""Generated model of the five-link biped: see generated/README.md."""
