"""Control side of the stack: controllers, the agent node, the closed-loop simulation and launcher."""
