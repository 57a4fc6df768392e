"""Controller design, analysis and runtime objects for the AMB spindle, and the nodes that host them."""
