"""fjrtune.app."""
