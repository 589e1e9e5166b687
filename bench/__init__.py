"""rcrid benchmarks (``make bench``): each module prints one table, ratios against a baseline."""
