"""What the emitter models, and how: the scene analysis that splits the
panorama into a near field (an emissive mesh), a far field (a dome at
infinity) and a sun (a distant light), and the meshes of the near field
(the shared culling and hole filling, the adaptive quadtree)."""
