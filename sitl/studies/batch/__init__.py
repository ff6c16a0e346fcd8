"""N vehicles stepped together: the scalar tick's arithmetic over a vehicle axis, compiled (docs/batch.md)."""
