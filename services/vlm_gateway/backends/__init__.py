"""Gateway backends, registered by name: openai, qwen, dinox, local, oracle."""
