"""py_trees leaves. Each docstring lists the blackboard keys it reads [r] and writes [w]."""
