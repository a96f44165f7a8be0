"""Core data and conventions shared by every stage: panorama mapping, colour,
image I/O, method registries, quality presets and stage records."""
