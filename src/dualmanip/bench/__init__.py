"""The benchmark: the paper's grid of tasks × settings × methods × trials, a resumable result store,
local and Ray executors, and the paper's Tables I–III with plots."""
