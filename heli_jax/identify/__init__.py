"""System identification: rig logs (CSV, MATLAB), their checks and mappings, the fit and its validation."""
