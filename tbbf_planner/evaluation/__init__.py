"""End-to-end evaluation: the harness of trials on fresh demonstrations (``tbbf evaluate``), the regression
suite of transfer problems and the seed-0 success-rate benchmark."""
