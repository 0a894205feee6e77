"""What a user asks for, parsed and checked before any work: config files and overrides, bounded
parsing of untrusted text, resource limits."""
