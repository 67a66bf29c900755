"""Car-side donkeycar parts: small classes with plain inputs and outputs, no training code."""
