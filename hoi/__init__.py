"""Hand–object library shared by stages: hands, objects, geometry, physics, metrics."""
