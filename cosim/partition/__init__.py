"""Network partition: MDS of the link graph, DPGMM, baselines and their evaluation."""
