"""Multi-host tests: the nodes in separate network namespaces (`make multihost`)."""
