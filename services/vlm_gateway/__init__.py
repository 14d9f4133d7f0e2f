"""VLM gateway: the paper's prompts over OpenAI/Qwen/DINO-X/local backends, cached in Redis."""
