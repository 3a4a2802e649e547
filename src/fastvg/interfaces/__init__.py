"""Ways to talk to the agent: terminal chat, command line, web page and HTTP API, robot middleware."""
