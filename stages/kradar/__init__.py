"""K-RADAR: geometry constants, the on-disk reader, a MAT level-5 reader, the scene simulator,
the elevation projection and the Zarr layout of projected frames (docs/kradar.md)."""
