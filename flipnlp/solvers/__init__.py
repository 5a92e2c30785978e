"""The solvers of one problem: Ipopt on the transcribed NLP, the paper's Adam, C code generation, sensitivities."""
