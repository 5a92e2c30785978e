"""Files a run leaves: run directories and their manifest, warm starts, exports for other tools."""
