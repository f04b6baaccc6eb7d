"""Test-only laws, registered for a test by `tests.conftest.law_plugins` (never installed)."""


def broken(x, c):
    """Linear, until it raises at t >= 0.05 s in an agent that follows two neighbours or more."""
    if len(x.neighbours) >= 2 and x.t >= 0.05:
        raise ZeroDivisionError("the test law divides by zero\nand says more on a second line")
    return 0.5 * (x.rel_neighbours + c.offset - c.neighbour_offsets).sum(axis=0)


def wrong_shape(x, c):
    """Returns a velocity of one coordinate too many."""
    return (x.rel_neighbours + c.offset - c.neighbour_offsets).sum(axis=0).tolist() + [0.0]
