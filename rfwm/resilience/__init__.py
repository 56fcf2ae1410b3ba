"""Adaptive resilience (Sec. III-C): the latent-inconsistency detector, HSV re-alignment
(E7) and the online-adapted repair VAE (E8), wired around a running C-JEPA agent."""
