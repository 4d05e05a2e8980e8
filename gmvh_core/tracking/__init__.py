"""Point tracking on clips: ROI grid with row re-seeding, backends, diagnostics."""
