"""Bundled data: FRFs, robot parameters, drum layout (package data)."""
