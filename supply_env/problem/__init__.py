"""The problem's data: `Scenario` (validated), the paper's scenarios, scenario files and sources."""
