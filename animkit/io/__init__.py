"""Input and output at the boundary: USD (the only module importing pxr), meshes (the only place importing trimesh), .npz."""
