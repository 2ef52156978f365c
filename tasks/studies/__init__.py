"""Studies: questions answered with the stages (layer: core <- stages <- studies <- reproduce / flows <- CLI)."""
