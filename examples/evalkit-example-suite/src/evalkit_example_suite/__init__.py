"""An example evalkit suite plug-in (``point_reach``); see :mod:`evalkit_example_suite.suite`."""
