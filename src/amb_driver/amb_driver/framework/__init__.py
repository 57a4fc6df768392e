"""The node framework every package builds on: executor, diagnostics, QoS, wire codec,
parameters, sample-aligned inputs, processes, bags and command-line arguments. No plant here."""
