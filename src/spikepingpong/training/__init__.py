"""Training the project's learned models on data it renders itself."""
