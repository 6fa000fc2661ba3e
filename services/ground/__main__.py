from services.ground.service import main

main()
