"""Road profiles and the 2-DOF quarter car of the RRSA HIL bench."""
