"""The Lyapunov analysis of Eq. 19 over many starts: the grid, the compiled evaluation, the
classification of starts, zones, the saved result, and what goes beyond the grid (headings,
horizon profiles, the random-start certificate, counterexample search) and comparison."""
