"""LeRobot policies that use relation embeddings. Importing a policy folder registers its type with LeRobot."""
