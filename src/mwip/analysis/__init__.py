"""Analysis of a designed loop: design verdicts and the sampled-loop linearisation."""
