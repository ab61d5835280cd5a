"""fjrtune.robot."""
