"""DMVFN-Act action-conditioned video prediction on the CPU."""
