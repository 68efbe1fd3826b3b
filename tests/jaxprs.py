"""Walking jaxprs in tests: every dot_general of a program, nested jaxprs included."""


def dot_generals(jaxpr) -> list:
    """The dot_general equations of a (closed) jaxpr and of every jaxpr nested in it."""
    jaxpr = getattr(jaxpr, "jaxpr", jaxpr)
    found = []
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "dot_general":
            found.append(eqn)
        for value in eqn.params.values():
            for sub in value if isinstance(value, (tuple, list)) else (value,):
                if hasattr(sub, "eqns") or hasattr(getattr(sub, "jaxpr", None), "eqns"):
                    found += dot_generals(sub)
    return found
