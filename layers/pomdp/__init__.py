"""Pure POMDP math: model, belief, Cassandra format, policies, solvers and simulation."""
