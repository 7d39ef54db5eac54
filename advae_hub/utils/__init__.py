"""Bottom-layer helpers every stage may use: atomic writes, the versioned registry, mixed precision, chunked builds."""
