"""Problem sets shared by the tests and `make bench-problems`: optimal control problems from
other tools' example sets and this project's examples (ocp.py), each with an IPOPT oracle and a
numpy check of the constraints."""
