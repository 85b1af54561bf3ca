"""Twin curves of the assets: the operating point and key a curve is held under, and the store that
holds, loads and builds them once."""
