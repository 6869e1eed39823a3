"""kinematics layer of the Morphing MILR console."""
