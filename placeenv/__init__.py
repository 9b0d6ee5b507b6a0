"""placeenv: the Gymnasium environment PlaceMatch-v0, its wrappers and agents."""
