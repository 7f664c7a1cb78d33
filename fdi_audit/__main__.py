from fdi_audit.cli import main

main()
