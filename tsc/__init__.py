"""TSC: Transition State Clustering (Krishnan et al.), arrays in, arrays out."""
