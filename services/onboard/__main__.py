from services.onboard.service import main

main()
