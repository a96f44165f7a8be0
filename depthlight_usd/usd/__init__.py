"""USD helpers: schema plugin registration, layer authoring, validation."""
