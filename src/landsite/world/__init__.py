"""The embedded world: procedural city, ray-cast RGB-D camera, flight, and truth."""
