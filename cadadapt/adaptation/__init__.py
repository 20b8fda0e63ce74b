"""The adaptation stage: association, deformation, the moving intersection,
smoothing, the NURBS and RBF methods, the checks, the volume grid."""
