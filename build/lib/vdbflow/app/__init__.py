"""Use cases: advecting a key frame into a result, the demo, its scene and its report."""
