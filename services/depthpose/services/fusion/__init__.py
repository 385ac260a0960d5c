"""The fusion service: local optimisation, the vote, and the final pose per frame."""
