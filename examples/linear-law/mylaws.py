"""A user's control law for formation-swarm, installed as a package of its own."""


def linear(x, c):  # v_i = k Σ_j (x_j − x_i + δ_i − δ_j)
    """Linear consensus: v_i = k sum_j (x_j - x_i + delta_i - delta_j) over the neighbours followed."""
    return c.params["k"] * (x.rel_neighbours + c.offset - c.neighbour_offsets).sum(axis=0)


def validate(params, dim):
    """[control.params] must be k > 0 (1/s) and nothing else; ValueError("key: reason")."""
    if "k" not in params:
        raise ValueError("k: required, the gain in 1/s")
    k = params["k"]
    if not isinstance(k, float) or not k > 0:
        raise ValueError(f"k: must be a positive number, got {k!r}")
    for key in params:
        if key != "k":
            raise ValueError(f"{key}: the linear law takes only k")


linear.validate = validate
linear.example_params = {"k": 2.0}  # what `formation laws check linear` runs with by default
