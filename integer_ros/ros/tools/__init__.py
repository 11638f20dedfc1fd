"""Tools that drive nodes over DDS: a node in a child process, live evaluation, soak, adaptation experiment."""
