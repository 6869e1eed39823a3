"""hardware layer of the Morphing MILR console."""
