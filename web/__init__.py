"""The operator console's page: static files only, installed with the package as its data.

It is a package so that a wheel carries the page (``server.api.web_dir`` finds it without importing it);
no Python runs from here.
"""
