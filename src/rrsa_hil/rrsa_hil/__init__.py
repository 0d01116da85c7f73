"""In-process engine, scenarios, CLI (rrsa), recorder and studies of the RRSA HIL bench.

Subpackages, each importing only those below it (scripts/check_layers.py enforces it):
cli > tools > (graph | studies | nodes) > analysis > bag > sim > config > (errors, output).
"""
