"""The Lyapunov analysis of Eq. 19 over many starts: the options (checked once), the conventions
(``strict`` or ``paper``) and the outcome rule, the grid, the compiled evaluation, the
classification of starts, the zones, the result and its files, what goes beyond the grid
(headings, horizon profiles, the random-start certificate, the counterexample search) and the
comparison of agents; :func:`lyapunav.analyze` runs it."""
