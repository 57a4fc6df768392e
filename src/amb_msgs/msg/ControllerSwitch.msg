# A controller switch of the stabilizer or the add-on node on /amb/switch (issue #7): what changed,
# at which sample, why, and what runs afterwards. Published reliable and latched (EVENT_QOS), so a
# node that joins late learns the active design from the latest "started" or "applied" event.

std_msgs/Header header     # stamp: time of `sample`, s
uint64 sample              # applied: the first sample the new configuration's output is for (the stabilizer's command answering it, the add-on's correction applying to it); started, accepted, rejected: the last sample the node had processed when the request came (0 before the first)
string node                # name of the node that reports, e.g. "amb_stabilizer", "amb_addon"
string event               # "started" (once, at start-up), "accepted" (validated, waiting for its sample boundary), "applied" (in effect from `sample` on) or "rejected" (nothing changed)
string[] parameters        # names of the parameters of the request, e.g. ["mode", "design_file"] (change_reason is reported in `reason`)
string[] old_values        # their values before the request, as text, in the order of `parameters` ("" at start-up)
string[] new_values        # the values requested, as text, in the order of `parameters`
string reason              # why: the requester's change_reason set in the same call, else "parameter request" ("start-up" at start-up); for "rejected" the rejection reason
string active              # what runs after the event: for the add-on "off" or "<mode> from <design file>", for the stabilizer the controller file
string active_sha256       # SHA-256 (hex) of the active design file, "" when none is active
