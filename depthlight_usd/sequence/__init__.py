"""Plate sequences: frame patterns and ranges, camera tracks (USD, Nuke
``.chan``, CSV) anchored into the shot's world, and the fusion of many
frames into one panorama (docs/sequences.md)."""
