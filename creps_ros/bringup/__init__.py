"""Bring-up: the node graph, the runner that starts it from the pip environment, the
operator client, and the end-to-end demo (`make demo`)."""
