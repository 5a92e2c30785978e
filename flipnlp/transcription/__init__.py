"""From the continuous problem to an NLP: shooting and collocation, their derivative blocks, the flip window."""
