"""Pictures: contact sheets, recordings and figures."""
