"""server layer of the Morphing MILR console."""
