"""The sampled-data loop: scenarios and scenario files, speed profiles, the loop, results."""
