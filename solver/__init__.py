"""fjrtune.solver."""
