"""The maths as pure functions on arrays with a leading copy axis: cells, density, quadrature, coverage."""
