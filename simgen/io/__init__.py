"""Files of a built scene: the TUM-layout writers and readers (dataset), scene-wide files
(scene.glb, preview.png), dataset statistics."""
