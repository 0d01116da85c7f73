"""In-process engine, scenarios, CLI (rrsa), recorder and studies of the RRSA HIL bench."""
