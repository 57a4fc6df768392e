# Sec. 2.3-2.4: closed-loop identification of the unstable rotor under the commissioning LQGi.
# Each record of the excitation plan runs on its own lockstep graph (driver, stabilizer with
# excitation_lockstep, identification recorder) into its own bag, then the offline pipeline:
# high-order ARX (eq. 2.7-2.8), balanced truncation, the frequency responses (eq. 2.10-2.12), the
# uncertainty weight W_r (eq. 2.13-2.14) and the tip dynamics (eq. 2.22-2.24). `plan: default` is
# amb_ident.excitation's plan (noise on all four channels, a multisine per channel, a hammer per tip
# axis; 15.6 s of samples); `identify plan` prints it in this file's layout to edit.
scenario: identification
version: 1
description: Sec. 2.3-2.4, closed-loop identification with the default excitation plan
controller: commissioning
identification:
  kind: plan
  plan: default
  seed: 0
