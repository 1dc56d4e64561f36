"""Drawing configurations as the paper's figures look."""
