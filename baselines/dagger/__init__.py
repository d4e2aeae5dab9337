"""The teacher-student recipe: a cost-to-go expert (`expert`), DAgger into the paper's Fig. 1 network
(`train`), and the agents that run its models (`agent`)."""
