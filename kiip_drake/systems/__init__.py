"""The KIIP perception and sequencing LeafSystems."""
