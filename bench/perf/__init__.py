"""Speed benchmarks, apart from the tests: the plants (``plants``), our controllers through the runner
(``controllers``), beside the peers (``peers``), the speed targets (``targets``) and the paper grid's
wall time (``grid``)."""
