"""The plate-consistent light fit: clusters, transport on the depth panorama, the solver."""
